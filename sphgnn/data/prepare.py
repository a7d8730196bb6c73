"""Datasets made ready for training, without MATLAB: Matterport3D's skyboxes and undistorted depth
views stitched into equirectangular panoramas, Stanford2D3D checked and listed, and the summary of
every panorama.

Matterport3D ships no panoramas: per tripod spot, 6 skybox faces of colour
(``matterport_skybox_images/<pano>_skybox<k>_sami.jpg``) and 18 perspective depth views
(``undistorted_depth_images``: z-depth, 1/4000 m, 0 = no reading) with their intrinsics and
camera-to-world poses (``undistorted_camera_parameters/<house>.conf``). Here:

* colour: every panorama pixel samples the skybox face its direction falls on (bilinear), the
  faces placed as UniFuse's ``stitch.m`` places them (:data:`SKYBOX_FACES`);
* depth: every depth pixel is lifted to a 3-D point by its view's intrinsics and pose, and the
  points are splatted into the panorama around the spot's centre (the mean of its cameras) with a
  z-buffer (the nearest point wins), as range; pixels no view sees stay 0 (invalid). The world is
  turned into the skybox's frame by :data:`PANORAMA_FROM_WORLD` (UniFuse's alignment). Exact
  reprojection, no single-centre approximation: no "fuzzy" caps.

The layout written is UniFuse's, which :class:`~sphgnn.data.Matterport3D` and the split lists
most papers publish name: ``<out>/<house>/pano_skybox_color/<pano>.jpg`` (JPEG quality
:data:`JPEG_QUALITY`), ``<out>/<house>/pano_depth/<pano>.png`` (uint16, 1/4000 m), and split
lists ``<out>/matterport3d_<split>.txt``.

Stanford2D3D ships equirectangular panoramas, so nothing is copied: its loader
(:class:`~sphgnn.data.Stanford2D3D`) converts the depth unit (1/512 m, 65535 invalid) and makes
the blank top and bottom bands invalid when it reads (:func:`~sphgnn.data.datasets.blank_bands`).
:func:`prepare_stanford2d3d` reads every panorama that way, reports what training will see, and
writes the official fold's lists with the validation panoramas the loader holds out.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import sampling
from .._io import atomic_write_bytes
from ..images import encode_png, read_rgb
from .datasets import Stanford2D3D, blank_bands, read_depth

log = logging.getLogger(__name__)

JPEG_QUALITY = 95
"""The prepared colour panoramas' JPEG quality."""

DEPTH_SCALE = 4000.0
"""Matterport3D's depth unit: 1/4000 m (0.25 mm); 0 = no reading."""

SKYBOX_FACES = ((-90.0, 90.0), (-90.0, 0.0), (0.0, 0.0), (90.0, 0.0), (180.0, 0.0), (-90.0, -90.0))
"""``skybox0 .. skybox5``: the (yaw, pitch) in degrees of each face's centre in the panorama
(yaw 0: the centre column, 90: a quarter turn right; pitch 90: up), as UniFuse's ``stitch.m``
places them (its ``vx`` / ``vy``); each face a 90 degree pinhole view whose image up points to
the zenith for the side faces (away from the yaw for the top face, towards it for the bottom)."""


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


PANORAMA_FROM_WORLD = np.diag([1.0, -1.0, -1.0]) @ _rotation_z(np.pi / 6)
"""Matterport3D's world (Z up) -> the skybox panorama's frame (x: the centre column, y: a quarter
turn right, z: down): the alignment of UniFuse's ``stitch.m`` (a view looking along world
longitude ``l`` lands at panorama yaw ``-l - 30`` degrees)."""


@dataclass(frozen=True)
class View:
    """One undistorted image of ``undistorted_camera_parameters``: its depth and colour file
    names, the intrinsics ``K`` [3, 3] (pixel rows counted from the bottom, as the dataset's
    images) and the camera-to-world pose [4, 4] of a camera looking along -z with +y up."""

    depth: str
    color: str
    intrinsics: np.ndarray
    pose: np.ndarray


def parse_camera_conf(text: str, source: str = "camera file") -> list[View]:
    """The views of an ``undistorted_camera_parameters/<house>.conf`` (``intrinsics_matrix`` lines
    set the intrinsics of the ``scan`` lines after them)."""
    views: list[View] = []
    intrinsics = None
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            if fields[0] == "intrinsics_matrix":
                intrinsics = np.array([float(v) for v in fields[1:10]]).reshape(3, 3)
                if len(fields) != 10:
                    raise ValueError
            elif fields[0] == "scan":
                if intrinsics is None:
                    raise ValueError("a scan line before any intrinsics_matrix line")
                if len(fields) != 19:
                    raise ValueError
                pose = np.array([float(v) for v in fields[3:19]]).reshape(4, 4)
                views.append(View(fields[1], fields[2], intrinsics, pose))
        except ValueError as error:
            reason = str(error) or (
                "expected 'intrinsics_matrix <9 numbers>' or 'scan <depth> <color> <16 numbers>'"
            )
            raise ValueError(f"{source}:{number}: {reason}, got {line.strip()!r}") from None
    if not views:
        raise ValueError(f"{source} lists no scan lines")
    return views


def _face_basis(yaw: float, pitch: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, right and image-down unit vectors of a view at ``yaw`` / ``pitch`` (degrees) in
    the panorama frame."""
    y, p = np.radians(yaw), np.radians(pitch)
    forward = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), -np.sin(p)])
    right = np.array([-np.sin(y), np.cos(y), 0.0])
    return forward, right, np.cross(forward, right)


def skybox_to_equirect(faces: list[np.ndarray], height: int) -> np.ndarray:
    """Six square skybox faces ([S, S, 3], ``skybox0 .. skybox5``) -> an equirectangular RGB uint8
    panorama [height, 2 height, 3]: each pixel samples the face its direction falls on, bilinear."""
    if len(faces) != 6 or any(f.ndim != 3 or f.shape[0] != f.shape[1] for f in faces):
        raise ValueError("skybox_to_equirect needs 6 square faces [S, S, 3]")
    d = sampling.pixel_directions(height, 2 * height).reshape(-1, 3)
    bases = [_face_basis(*face) for face in SKYBOX_FACES]
    along = np.stack([d @ forward for forward, _, _ in bases])  # [6, N]
    owner = along.argmax(axis=0)
    out = np.zeros((d.shape[0], 3), np.float32)
    for k, (face, (forward, right, down)) in enumerate(zip(faces, bases)):
        mine = owner == k
        z = d[mine] @ forward
        size = face.shape[0]
        u = ((d[mine] @ right) / z + 1) * size / 2 - 0.5
        v = ((d[mine] @ down) / z + 1) * size / 2 - 0.5
        sampled = cv2.remap(
            face.astype(np.float32),
            u.astype(np.float32)[:, None],
            v.astype(np.float32)[:, None],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out[mine] = sampled.reshape(-1, 3)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8).reshape(height, 2 * height, 3)


def view_points(depth: np.ndarray, view: View) -> np.ndarray:
    """The world points [M, 3] of a depth view's valid pixels (``depth``: z-depth in metres, rows
    stored top first; the intrinsics count rows from the bottom)."""
    h, w = depth.shape
    rows, cols = np.nonzero(depth > 0)
    z = depth[rows, cols].astype(np.float64)
    k = view.intrinsics
    x = (cols - k[0, 2]) / k[0, 0]
    y = (h - 1 - rows - k[1, 2]) / k[1, 1]
    camera = np.stack([x * z, y * z, -z, np.ones_like(z)])
    return (view.pose @ camera)[:3].T


def views_to_equirect_depth(
    depths: list[np.ndarray], views: list[View], height: int, centre: np.ndarray | None = None
) -> np.ndarray:
    """Depth views (z-depth in metres, 0 = none) of one spot -> equirectangular range float32
    [height, 2 height] around ``centre`` (default: the mean of the views' camera centres), in the
    skybox's frame: every point splatted to its pixel, the nearest kept; 0 where no view sees."""
    if centre is None:
        centre = np.mean([v.pose[:3, 3] for v in views], axis=0)
    width = 2 * height
    best = np.full(height * width, np.inf)
    for depth, view in zip(depths, views):
        q = (view_points(depth, view) - centre) @ PANORAMA_FROM_WORLD.T
        distance = np.linalg.norm(q, axis=1)
        u, v = sampling.direction_to_pixel(q, height, width)
        index = np.clip(v.astype(np.int64), 0, height - 1) * width + (u.astype(np.int64) % width)
        order = np.argsort(-distance, kind="stable")  # the nearest written last
        view_best = np.full_like(best, np.inf)
        view_best[index[order]] = distance[order]
        best = np.minimum(best, view_best)
    best[~np.isfinite(best)] = 0.0
    return best.astype(np.float32).reshape(height, width)


def summary(depth: np.ndarray) -> dict[str, float]:
    """What a prepared panorama's depth holds: the valid share and the depth range (m)."""
    valid = depth > 0
    values = depth[valid]
    return {
        "valid": float(valid.mean()),
        "min": float(values.min()) if values.size else 0.0,
        "max": float(values.max()) if values.size else 0.0,
    }


_SPOT = re.compile(r"^(.+)_d(\d)_(\d)\.png$")


def prepare_matterport3d(
    root: str | Path,
    out: str | Path,
    height: int = 512,
    splits: dict[str, list[str]] | None = None,
    overwrite: bool = False,
) -> list[dict]:
    """Stitch every spot of every house under ``root`` (Matterport3D's layout) into ``out``.

    ``splits`` maps a split name to its houses (Matterport3D's ``scenes_<split>.txt``) and writes
    ``matterport3d_<split>.txt``; ``matterport3d_all.txt`` lists every panorama. Existing
    panoramas are kept unless ``overwrite``. Returns one summary per panorama (house, panorama,
    valid share, depth range); spots without their 18 views or 6 faces are skipped, said so.
    """
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a folder (the Matterport3D houses, --root)")
    houses = sorted(p for p in root.iterdir() if (p / "undistorted_camera_parameters").is_dir())
    if not houses:
        raise ValueError(
            f"{root} holds no Matterport3D house (a folder with undistorted_camera_parameters/)"
        )
    rows: list[dict] = []
    lines: dict[str, list[str]] = {}
    for house in houses:
        conf = house / "undistorted_camera_parameters" / f"{house.name}.conf"
        views = parse_camera_conf(conf.read_text(), str(conf))
        spots: dict[str, list[View]] = {}
        for view in views:
            match = _SPOT.match(view.depth)
            if match is None:
                raise ValueError(f"{conf}: depth file {view.depth!r} is not <pano>_d<c>_<y>.png")
            spots.setdefault(match.group(1), []).append(view)
        for pano, spot in sorted(spots.items()):
            color = out / house.name / "pano_skybox_color" / f"{pano}.jpg"
            depth_path = out / house.name / "pano_depth" / f"{pano}.png"
            faces = [
                house / "matterport_skybox_images" / f"{pano}_skybox{k}_sami.jpg" for k in range(6)
            ]
            if len(spot) != 18 or not all(f.is_file() for f in faces):
                log.warning(
                    "skipped %s/%s: %d of 18 depth views, %d of 6 skybox faces",
                    house.name,
                    pano,
                    len(spot),
                    sum(f.is_file() for f in faces),
                )
                continue
            if overwrite or not (color.is_file() and depth_path.is_file()):
                rgb = skybox_to_equirect([read_rgb(f) for f in faces], height)
                views = house / "undistorted_depth_images"
                depths = [read_depth(views / v.depth, str(conf), DEPTH_SCALE) for v in spot]
                depth = views_to_equirect_depth(depths, spot, height)
                jpeg = cv2.imencode(
                    ".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
                )
                atomic_write_bytes(color, jpeg[1].tobytes())
                stored = np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)
                scale = {"depth_unit": "1/4000 m", "depth_scale": str(1 / DEPTH_SCALE)}
                atomic_write_bytes(depth_path, encode_png(stored, scale))
            else:
                depth = read_depth(depth_path, "an earlier sphgnn-prepare", DEPTH_SCALE)
            line = f"{house.name}/pano_skybox_color/{pano}.jpg {house.name}/pano_depth/{pano}.png"
            lines.setdefault(house.name, []).append(line)
            rows.append({"house": house.name, "panorama": pano, **summary(depth)})
    everything = [line for house in sorted(lines) for line in lines[house]]
    atomic_write_bytes(out / "matterport3d_all.txt", ("\n".join(everything) + "\n").encode())
    for split, names in (splits or {}).items():
        chosen = [line for name in names for line in lines.get(name, [])]
        text = "\n".join(chosen) + "\n" if chosen else ""
        atomic_write_bytes(out / f"matterport3d_{split}.txt", text.encode())
    return rows


def prepare_stanford2d3d(root: str | Path, out: str | Path) -> list[dict]:
    """Read every panorama of Stanford2D3D's official fold 1 under ``root`` as training reads it
    (depth in metres, blank bands invalid, the loader's checks) and write its split lists into
    ``out``: ``stanford2d3d_<split>.txt`` for ``train``, ``val`` (every 20th panorama of the
    training areas) and ``test`` (areas 5a and 5b), ``<rgb> <depth>`` paths relative to ``root``,
    which ``split_file=`` and ``data.train_split`` / ``val_split`` / ``test_split`` take as they
    are.

    Returns one summary per panorama: area, panorama, split, the blank bands' rows (top, bottom)
    and what is left (valid share, depth range in m). Missing areas of the fold are named (they
    change which panoramas validation holds out); a split with none of its areas is skipped and
    an earlier list of it removed, said so. Raises ``FileNotFoundError`` naming the layout
    expected when ``root`` holds no panorama, or the depth files that are missing.
    """
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a folder (Stanford2D3D's areas, --root)")
    areas = [a for split in Stanford2D3D.FOLD1.values() for a in split]
    absent = [a for a in areas if not (root / a / "pano" / "rgb").is_dir()]
    if absent:
        log.warning("%s holds no %s: the lists leave them out", root, ", ".join(absent))
    splits: dict[str, Stanford2D3D] = {}
    skipped: dict[str, FileNotFoundError] = {}
    for split in ("train", "val", "test"):
        try:
            splits[split] = Stanford2D3D(root, split, to_sphere=None)
        except FileNotFoundError as error:  # the loader names the layout it expected
            skipped[split] = error
    if not splits:
        raise skipped["train"]
    lost = [f for data in splits.values() for f in data.missing_files()]
    if lost:
        raise FileNotFoundError(f"{len(lost)} file(s) missing, first: {lost[0]}")
    for split, error in skipped.items():  # only now: a failed run keeps the earlier lists
        log.warning("skipped the %s split: %s", split, error)
        stale = out / f"stanford2d3d_{split}.txt"
        if stale.is_file():
            stale.unlink()
            log.warning("removed %s, the list of an earlier run", stale)
    rows: list[dict] = []
    for split, data in splits.items():
        lines = []
        for i, entry in enumerate(data.entries):
            rgb, depth = data.checked(i)  # at the files' own size: nothing resampled
            top, bottom = blank_bands(rgb)
            colour = entry.rgb.relative_to(root)
            rows.append(
                {"area": colour.parts[0], "panorama": data.name(i), "split": split, "top": top}
                | {"bottom": bottom, **summary(depth)}
            )
            lines.append(f"{colour} {entry.depth.relative_to(root)}")
        text = "\n".join(lines) + "\n" if lines else ""
        atomic_write_bytes(out / f"stanford2d3d_{split}.txt", text.encode())
    return rows


__all__ = [
    "DEPTH_SCALE",
    "JPEG_QUALITY",
    "PANORAMA_FROM_WORLD",
    "SKYBOX_FACES",
    "View",
    "parse_camera_conf",
    "prepare_matterport3d",
    "prepare_stanford2d3d",
    "skybox_to_equirect",
    "summary",
    "view_points",
    "views_to_equirect_depth",
]
