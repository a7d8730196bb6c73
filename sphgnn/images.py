"""Image files: RGB and 16-bit millimetre depth PNGs written atomically, and photos read strictly.

:func:`read_rgb` refuses what would otherwise be silently wrong: a truncated JPEG or PNG (OpenCV
fills the missing rows with grey and carries on), an image too large to process within the
memory budget (read from the header, before decoding), and it ignores EXIF orientation, which
has no meaning for an equirectangular panorama (a camera's "rotate 180°" tag would turn it upside
down).
"""

from __future__ import annotations

import os
import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ._io import atomic_write_bytes, check_regular_file

DEPTH_PNG_SCALE = 1000.0
"""16-bit depth PNGs store millimetres: metres = value / 1000 (0 = no depth)."""

DEPTH_PNG_TEXT = {"depth_unit": "mm", "depth_scale": "0.001"}
"""The PNG text chunks (``tEXt``) of every depth PNG written here: the unit of its values, and
metres per unit, so that a reader need not guess (0 = no depth)."""

MAX_MEGAPIXELS = 100.0
"""Default limit of :func:`read_rgb`: 100 megapixels (e.g. 14142 x 7071) decode within about
2 GB together with the outputs written at the input's size."""


def encode_rgb_png(rgb: np.ndarray) -> bytes:
    """An RGB uint8 image [H, W, 3] as PNG bytes (OpenCV stores BGR; the flip happens here)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(
            f"expected an RGB uint8 image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}"
        )
    return encode_png(np.ascontiguousarray(rgb[..., ::-1]))


def encode_depth_png(depth: np.ndarray) -> bytes:
    """Metric depth [H, W] as uint16 PNG bytes of millimetres (clipped to 0 .. 65.535 m)."""
    if depth.ndim != 2:
        raise ValueError(f"expected a depth map [H, W], got shape {list(depth.shape)}")
    mm = np.clip(np.round(np.nan_to_num(depth, nan=0.0) * DEPTH_PNG_SCALE), 0, 65535)
    return encode_png(mm.astype(np.uint16), DEPTH_PNG_TEXT)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def with_png_text(png: bytes, text: dict[str, str]) -> bytes:
    """``png`` with a ``tEXt`` chunk per ``key: value`` (Latin-1) right after its header."""
    if not png.startswith(_PNG_SIGNATURE) or png[12:16] != b"IHDR":
        raise ValueError("not a PNG stream")
    header_end = 8 + 8 + int.from_bytes(png[8:12], "big") + 4
    chunks = b""
    for key, value in text.items():
        body = b"tEXt" + key.encode("latin-1") + b"\0" + value.encode("latin-1")
        crc = zlib.crc32(body).to_bytes(4, "big")
        chunks += (len(body) - 4).to_bytes(4, "big") + body + crc
    return png[:header_end] + chunks + png[header_end:]


def png_text(data: bytes) -> dict[str, str]:
    """The ``tEXt`` chunks of PNG bytes, ``{keyword: text}`` (``{}`` for none)."""
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError("not a PNG stream")
    found, at = {}, 8
    while at + 8 <= len(data):
        length, kind = int.from_bytes(data[at : at + 4], "big"), data[at + 4 : at + 8]
        if kind == b"tEXt":
            key, _, value = data[at + 8 : at + 8 + length].partition(b"\0")
            found[key.decode("latin-1")] = value.decode("latin-1")
        if kind == b"IEND":
            break
        at += 12 + length
    return found


def write_rgb_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image [H, W, 3] as a PNG, atomically."""
    return atomic_write_bytes(path, encode_rgb_png(rgb))


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write metric depth [H, W] as a uint16 PNG of millimetres, atomically."""
    return atomic_write_bytes(path, encode_depth_png(depth))


_GPANO = {
    key: re.compile(rb"GPano:" + key.encode() + rb"""(?:\s*=\s*["']([^"']*)["']|\s*>\s*([^<]*)<)""")
    for key in ("PosePitchDegrees", "PoseRollDegrees")
}

XMP_SEARCH_BYTES = 1 << 20
"""How much of a file :func:`read_gpano_pose` searches: XMP packets sit before the image data."""


def gpano_pose(data: bytes) -> tuple[float, float] | None:
    """The camera's ``(pitch, roll)`` in degrees from a GPano XMP packet in ``data``
    (``GPano:PosePitchDegrees``: the centre's angle above the horizon; ``GPano:PoseRollDegrees``:
    positive turns the horizon counterclockwise in the image), as attributes or elements; a
    missing one reads 0. ``None`` when the file states neither."""
    found = {}
    for key, pattern in _GPANO.items():
        match = pattern.search(data)
        if match:
            text = (match.group(1) or match.group(2) or b"").strip()
            try:
                found[key] = float(text)
            except ValueError:
                raise ValueError(
                    f"GPano:{key} is {text.decode('latin-1')!r}, not an angle"
                ) from None
    if not found:
        return None
    return found.get("PosePitchDegrees", 0.0), found.get("PoseRollDegrees", 0.0)


def read_gpano_pose(path: str | os.PathLike) -> tuple[float, float] | None:
    """:func:`gpano_pose` of the first :data:`XMP_SEARCH_BYTES` of a file."""
    with open(path, "rb") as f:
        head = f.read(XMP_SEARCH_BYTES)
    try:
        return gpano_pose(head)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """The metric depth float32 [H, W] of a 16-bit depth PNG: in the scale its ``depth_scale``
    text chunk states (:data:`DEPTH_PNG_TEXT`), millimetres without one."""
    data = Path(path).read_bytes()
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16 or image.ndim != 2:
        raise ValueError(f"{path} is not a 16-bit single-channel depth PNG")
    scale = png_text(data).get("depth_scale", DEPTH_PNG_TEXT["depth_scale"])
    try:
        units_per_metre = (
            DEPTH_PNG_SCALE if scale == DEPTH_PNG_TEXT["depth_scale"] else 1 / float(scale)
        )
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"{path}: its depth_scale text chunk {scale!r} is not a scale") from None
    return image.astype(np.float32) / np.float32(units_per_metre)


IMAGE_FORMATS = ("PNG", "JPEG", "BMP", "TIFF", "WebP")
"""The formats :func:`read_rgb` accepts: those whose size it reads from the header."""

ASPECT_TOLERANCE = 0.04
"""How far width / height may be from 2 for an image to count as an equirectangular panorama."""

MIN_PANORAMA_HEIGHT = 16
"""Fewest rows of a panorama that is predicted or trained on (11.25 degrees a pixel)."""


@dataclass(frozen=True)
class ImageHeader:
    """What a file's header says: its format, size and whether the data runs to its end marker
    (``complete``: a JPEG's end of image, a PNG's IEND chunk; always true for the other formats,
    whose decoders refuse short data)."""

    format: str
    height: int
    width: int
    complete: bool = True


def image_header(data: bytes) -> ImageHeader | None:
    """The :class:`ImageHeader` of PNG, JPEG, BMP, TIFF or WebP bytes, without decoding them;
    ``None`` for any other format or a header too short or inconsistent to read."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return _png_header(data)
        if data[:2] == b"\xff\xd8":
            return _jpeg_header(data)
        if data[:2] == b"BM":
            return _bmp_header(data)
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_header(data)
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            return _webp_header(data)
    except (struct.error, IndexError):
        return None
    return None


def image_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) from the header of an accepted format (:data:`IMAGE_FORMATS`), without
    decoding; ``None`` for other formats."""
    header = image_header(data)
    return None if header is None else (header.height, header.width)


def _png_header(data: bytes) -> ImageHeader | None:
    if data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    i, complete = 8, False
    while i + 8 <= len(data):  # chunk: length, type, data, CRC; a writer may append bytes after
        length, kind = struct.unpack(">I4s", data[i : i + 8])
        if kind == b"IEND":
            complete = True
            break
        i += 12 + length
    return ImageHeader("PNG", height, width, complete)


_ENTROPY_END = re.compile(rb"\xff[^\x00\xd0-\xd7\xff]")
"""The marker that ends a JPEG scan's entropy-coded data (0xFF 0x00 is a stuffed byte, 0xFF
0xD0-0xD7 a restart marker, 0xFF 0xFF a fill byte)."""


def _jpeg_header(data: bytes) -> ImageHeader | None:
    """Walks the marker segments, skipping each scan's entropy-coded data, to the end of image:
    an embedded thumbnail (inside its APP segment) cannot end the image early, and bytes after
    the end (XMP, motion-photo video) do not hide it."""
    i, size, n = 2, None, len(data)
    while i + 1 < n:
        if data[i] != 0xFF:  # stray bytes where a marker belongs: decoders skip them too
            i = data.find(b"\xff", i)
            if i < 0:
                break
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker == 0xD9:
            return None if size is None else ImageHeader("JPEG", *size, complete=True)
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if i + 4 > n:
            break
        length = struct.unpack(">H", data[i + 2 : i + 4])[0]
        if size is None and 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                break
            size = struct.unpack(">HH", data[i + 5 : i + 9])  # a start of frame
        i += 2 + length
        if marker == 0xDA:  # start of scan: its entropy-coded data runs to the next marker
            found = _ENTROPY_END.search(data, i)
            if found is None:
                break
            i = found.start()
    return None if size is None else ImageHeader("JPEG", *size, complete=False)


def _bmp_header(data: bytes) -> ImageHeader | None:
    if struct.unpack("<I", data[14:18])[0] == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
        width, height = struct.unpack("<HH", data[18:22])
    else:
        width, height = struct.unpack("<ii", data[18:26])  # negative height: rows top-down
    return ImageHeader("BMP", abs(height), abs(width))


def _tiff_header(data: bytes) -> ImageHeader | None:
    endian = "<" if data[:2] == b"II" else ">"
    offset = struct.unpack(endian + "I", data[4:8])[0]
    (count,) = struct.unpack(endian + "H", data[offset : offset + 2])
    found = {}
    for k in range(count):  # the first image's directory: ImageWidth 256, ImageLength 257
        tag, kind, _, value = struct.unpack(
            endian + "HHI4s", data[offset + 2 + 12 * k : offset + 14 + 12 * k]
        )
        if tag in (256, 257):
            fmt = endian + ("H" if kind == 3 else "I")
            found[tag] = struct.unpack(fmt, value[: struct.calcsize(fmt)])[0]
    if 256 not in found or 257 not in found:
        return None
    return ImageHeader("TIFF", found[257], found[256])


def _webp_header(data: bytes) -> ImageHeader | None:
    chunk = data[12:16]
    if chunk == b"VP8 " and data[23:26] == b"\x9d\x01\x2a":  # lossy: a key frame's header
        width, height = struct.unpack("<HH", data[26:30])
        return ImageHeader("WebP", height & 0x3FFF, width & 0x3FFF)
    if chunk == b"VP8L" and data[20] == 0x2F:  # lossless: 14-bit width - 1 and height - 1
        bits = struct.unpack("<I", data[21:25])[0]
        return ImageHeader("WebP", ((bits >> 14) & 0x3FFF) + 1, (bits & 0x3FFF) + 1)
    if chunk == b"VP8X":  # extended: 24-bit canvas width - 1 and height - 1
        width = int.from_bytes(data[24:27], "little") + 1
        height = int.from_bytes(data[27:30], "little") + 1
        return ImageHeader("WebP", height, width)
    return None


def check_panorama(height: int, width: int, name: str = "image") -> None:
    """Raise ``ValueError`` naming ``name`` unless ``height x width`` is an equirectangular
    panorama: width / height within :data:`ASPECT_TOLERANCE` of 2, at least
    :data:`MIN_PANORAMA_HEIGHT` rows."""
    if abs(width / height - 2.0) > ASPECT_TOLERANCE:
        raise ValueError(
            f"{name}: {height}x{width} is not an equirectangular panorama "
            f"(width / height = {width / height:.3f}, expected 2)"
        )
    if height < MIN_PANORAMA_HEIGHT:
        raise ValueError(
            f"{name}: {height}x{width} is too small for a panorama (at least "
            f"{MIN_PANORAMA_HEIGHT}x{2 * MIN_PANORAMA_HEIGHT})"
        )


def read_rgb(path: str | os.PathLike, max_megapixels: float = MAX_MEGAPIXELS) -> np.ndarray:
    """An RGB uint8 image [H, W, 3] from a file, as stored (EXIF orientation ignored; grey and
    alpha converted).

    Raises ``FileNotFoundError`` if there is no such file and ``ValueError`` naming the file if it
    is a folder or not a regular file, empty, not one of :data:`IMAGE_FORMATS`, truncated, or
    larger than ``max_megapixels`` (read from the header, before decoding).
    """
    path = Path(path)
    data = _read_regular_file(path, "an image")
    header = image_header(data)
    if header is None:
        raise ValueError(
            f"{path} is not a readable image (accepted: {', '.join(IMAGE_FORMATS)}, whose size is "
            "read before decoding)"
        )
    pixels = header.height * header.width
    if pixels > max_megapixels * 1e6:
        raise ValueError(
            f"{path} is {header.height}x{header.width} ({pixels / 1e6:.0f} megapixels), above "
            f"the limit of {max_megapixels:g} megapixels (--max-megapixels)"
        )
    if not header.complete:
        raise ValueError(f"{path} is truncated (the file ends before the image does)")
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as exc:
        raise ValueError(f"{path} is not a readable {header.format} image: {exc.err}") from None
    if image is None:
        raise ValueError(f"{path} is not a readable {header.format} image")
    if image.shape[0] * image.shape[1] > max_megapixels * 1e6:  # a header that lied
        raise ValueError(
            f"{path} is {image.shape[0]}x{image.shape[1]}, above {max_megapixels:g} megapixels"
        )
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _read_regular_file(path: Path, what: str) -> bytes:
    """The bytes of ``path``, or an error that says what is there instead of a file."""
    check_regular_file(path, what)
    data = path.read_bytes()
    if not data:
        raise ValueError(f"{path} is empty (0 bytes), not {what}")
    return data


def encode_png(image: np.ndarray, text: dict[str, str] | None = None) -> bytes:
    """An image as PNG bytes as OpenCV stores it (channels BGR), with ``text`` chunks
    (:func:`with_png_text`) if given."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("could not encode the image as PNG")
    return with_png_text(data.tobytes(), text) if text else data.tobytes()


__all__ = [
    "ASPECT_TOLERANCE",
    "DEPTH_PNG_SCALE",
    "DEPTH_PNG_TEXT",
    "IMAGE_FORMATS",
    "MAX_MEGAPIXELS",
    "MIN_PANORAMA_HEIGHT",
    "XMP_SEARCH_BYTES",
    "ImageHeader",
    "check_panorama",
    "encode_depth_png",
    "encode_png",
    "encode_rgb_png",
    "gpano_pose",
    "image_header",
    "image_size",
    "png_text",
    "read_depth_png",
    "read_gpano_pose",
    "read_rgb",
    "with_png_text",
    "write_depth_png",
    "write_rgb_png",
]
