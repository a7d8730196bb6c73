"""Image files read strictly: sizes from every accepted format's header, the end of a JPEG found
past thumbnails and before trailers, and files that are not images named as such."""

import os
import struct

import cv2
import numpy as np
import pytest

from sphgnn.images import (
    IMAGE_FORMATS,
    MIN_PANORAMA_HEIGHT,
    check_panorama,
    image_header,
    read_rgb,
)

H, W = 24, 48


def encoded(suffix, h=H, w=W, params=None):
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    flags = [v for item in (params or {}).items() for v in item]
    ok, data = cv2.imencode(suffix, rgb, flags)
    assert ok
    return data.tobytes()


@pytest.mark.parametrize(
    "suffix, params, fmt",
    [
        (".png", {}, "PNG"),
        (".jpg", {}, "JPEG"),
        (".jpg", {cv2.IMWRITE_JPEG_PROGRESSIVE: 1, cv2.IMWRITE_JPEG_RST_INTERVAL: 2}, "JPEG"),
        (".bmp", {}, "BMP"),
        (".tif", {}, "TIFF"),
        (".webp", {cv2.IMWRITE_WEBP_QUALITY: 80}, "WebP"),  # lossy: VP8
        (".webp", {cv2.IMWRITE_WEBP_QUALITY: 101}, "WebP"),  # lossless: VP8L
    ],
)
def test_every_accepted_format_gives_its_size_from_the_header(tmp_path, suffix, params, fmt):
    data = encoded(suffix, params=params)
    header = image_header(data)
    assert (header.format, header.height, header.width, header.complete) == (fmt, H, W, True)
    assert fmt in IMAGE_FORMATS
    path = tmp_path / f"pano{suffix}"
    path.write_bytes(data)
    assert read_rgb(path).shape == (H, W, 3)
    # the limit is applied from the header: a limit just below the image refuses it
    with pytest.raises(ValueError, match=f"pano{suffix} is {H}x{W} .* above the limit"):
        read_rgb(path, max_megapixels=(H * W - 1) / 1e6)


def test_other_formats_are_refused_naming_the_accepted_ones(tmp_path):
    path = tmp_path / "pano.ppm"
    path.write_bytes(encoded(".ppm"))  # OpenCV decodes it, but its size is not read first
    with pytest.raises(ValueError, match=r"pano.ppm is not a readable image \(accepted: PNG, JPEG"):
        read_rgb(path)


def app_segment(marker, payload):
    return bytes([0xFF, marker]) + struct.pack(">H", 2 + len(payload)) + payload


def test_a_jpeg_ends_at_its_own_end_marker_not_a_thumbnails_or_the_files():
    jpg = encoded(".jpg")
    thumbnail = encoded(".jpg", 8, 16)  # its end marker sits inside the APP1 segment
    tagged = jpg[:2] + app_segment(0xE1, b"Exif\0\0" + thumbnail) + jpg[2:]
    assert image_header(tagged).complete
    assert not image_header(tagged[:-200]).complete  # the thumbnail's end does not count
    # a motion photo: megabytes of video after the end of image (no end marker in the last KB)
    trailer = b"\0ftypmp42" + bytes(np.random.default_rng(1).integers(0, 255, 1 << 20, np.uint8))
    trailer = trailer.replace(b"\xff\xd9", b"\xff\x00")
    header = image_header(tagged + trailer)
    assert (header.height, header.width, header.complete) == (H, W, True)


def test_a_png_ends_at_its_iend_chunk_wherever_it_is():
    png = encoded(".png")
    assert image_header(png + b"\0" * 4096).complete  # bytes appended after IEND
    assert not image_header(png[:-12]).complete  # IEND cut off
    assert not image_header(png[: len(png) // 2]).complete


def test_files_that_are_not_images_say_what_they_are(tmp_path):
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.jpg is empty \(0 bytes\)"):
        read_rgb(empty)
    loop = tmp_path / "loop.jpg"
    os.symlink(loop, loop)
    with pytest.raises(FileNotFoundError, match="loop.jpg is a broken symbolic link"):
        read_rgb(loop)
    fifo = tmp_path / "fifo.jpg"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="fifo.jpg is not a regular file"):
        read_rgb(fifo)
    with pytest.raises(ValueError, match="is a folder, not an image"):
        read_rgb(tmp_path)
    with pytest.raises(FileNotFoundError, match="gone.jpg not found"):
        read_rgb(tmp_path / "gone.jpg")
    noise = tmp_path / "noise.jpg"
    noise.write_bytes(b"\xff\xd8" + bytes(range(256)) * 4)  # a JPEG signature and nothing else
    with pytest.raises(ValueError, match="noise.jpg is not a readable image"):
        read_rgb(noise)


@pytest.mark.parametrize(
    "height, width, message",
    [
        (40, 40, "not an equirectangular panorama"),
        (1, 2, "too small for a panorama"),
        (MIN_PANORAMA_HEIGHT - 1, 2 * MIN_PANORAMA_HEIGHT - 2, "too small"),
    ],
)
def test_panorama_shapes(height, width, message):
    with pytest.raises(ValueError, match=f"pano: {height}x{width} is {message}"):
        check_panorama(height, width, "pano")
    check_panorama(MIN_PANORAMA_HEIGHT, 2 * MIN_PANORAMA_HEIGHT, "pano")
    check_panorama(100, 203, "pano")  # within the aspect tolerance


def test_depth_pngs_carry_their_unit_and_are_read_in_the_scale_they_state(tmp_path):
    from sphgnn.images import encode_depth_png, png_text, read_depth_png, with_png_text

    depth = np.array([[0.0, 1.234], [2.5, 10.0]], np.float32)
    data = encode_depth_png(depth)
    assert png_text(data) == {"depth_unit": "mm", "depth_scale": "0.001"}
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.tolist() == [[0, 1234], [2500, 10000]]  # any PNG reader still reads it
    (tmp_path / "mm.png").write_bytes(data)
    np.testing.assert_array_equal(read_depth_png(tmp_path / "mm.png"), decoded / np.float32(1000))
    plain = cv2.imencode(".png", decoded)[1].tobytes()  # a file of 1/512 m (Stanford2D3D's unit)
    (tmp_path / "512.png").write_bytes(with_png_text(plain, {"depth_scale": str(1 / 512)}))
    np.testing.assert_allclose(read_depth_png(tmp_path / "512.png"), decoded / 512.0, rtol=1e-6)
    (tmp_path / "bad.png").write_bytes(with_png_text(plain, {"depth_scale": "cm"}))
    with pytest.raises(ValueError, match="depth_scale text chunk 'cm' is not a scale"):
        read_depth_png(tmp_path / "bad.png")
