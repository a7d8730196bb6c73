"""Between equirectangular panoramas and the icosphere (numpy + OpenCV).

Axes (the one place they are defined)
-------------------------------------
The paper's Eq. (1) and its inverse (supplementary, "Data Conversion") fix a right-handed frame:
``+x`` is the centre column of the panorama (longitude 0), ``+y`` is a quarter turn to its right
(``u = 3W/4``) and ``+z`` points *down*: the top image row is ``z = -1``. Up is therefore ``-z``.
Longitude ``atan2(y, x)`` runs from ``-pi`` at the left edge to ``pi`` at the right edge, where it
wraps; latitude ``atan2(z, hypot(x, y))`` runs from ``-pi/2`` (top) to ``pi/2`` (bottom).

Pixel coordinates ``(u, v)`` are continuous: ``u`` in ``[0, W)``, ``v`` in ``[0, H]``; the centre of
pixel ``(row i, column j)`` is ``(u, v) = (j + 0.5, i + 0.5)``.

Layout of sphere signals
------------------------
A signal at level ``l`` is an array ``[20 * 4**l, C]`` (or ``[20 * 4**l]``) in the face order of
:mod:`sphgnn.mesh`. The paper's triangle-resolution layout ``(MR, TR)`` packs the ``4**TR``
descendants of each level-MR face: ``[20 * 4**MR, 4**TR * C]`` with feature index
``s * C + c`` for sub-face ``s`` and channel ``c``. Sub-face ``s`` sits at the same place of every
face's slot frame (:func:`sphgnn.mesh.subface_order` for the labelling); since descendants are
contiguous, packing is a permutation within each face's block, and for ``"native"`` a plain
reshape (:func:`pack_subfaces`).

Maps are computed once per ``(level, H, W)`` and cached for the process.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import cv2
import numpy as np

from . import mesh
from ._checks import check_directions, check_image, check_level, check_size, level_of_faces

RESOLUTION_TABLE: dict[tuple[int, int], int] = {
    (32, 64): 4,
    (64, 128): 5,
    (128, 256): 6,
    (256, 512): 7,
    (512, 1024): 8,
}
"""The paper's Table 1: image resolution (H, W) -> spherical resolution SR (one face per pixel)."""

_REMAP_BLOCK = 1024  # cv2.remap maps must stay below 32767 in each dimension


# --------------------------------------------------------------------------- projection (Eq. 1)


def direction_to_pixel(xyz: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1): directions [..., 3] (any non-zero length) -> continuous pixel coordinates
    ``(u, v)``.

    ``u = (1 + atan2(y, x) / pi) * W / 2`` wrapped into ``[0, W)``;
    ``v = (0.5 + atan2(z, hypot(x, y)) / pi) * H`` in ``[0, H]``. Both float64 [...].
    """
    height, width = check_size(height, width)
    xyz = check_directions(xyz, "xyz")
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    u = (1.0 + np.arctan2(y, x) / np.pi) * width / 2.0
    u = np.where(u >= width, u - width, u)
    v = (0.5 + np.arctan2(z, np.hypot(x, y)) / np.pi) * height
    return u, v


def pixel_to_direction(u: np.ndarray, v: np.ndarray, height: int, width: int) -> np.ndarray:
    """Inverse of Eq. (1): continuous pixel coordinates -> unit directions float64 [..., 3].

    Longitude ``pi * (2u / W - 1)``, latitude ``pi * (v / H - 0.5)``; ``u`` may lie outside
    ``[0, W)`` (it wraps). Pixel ``(i, j)`` has its centre at ``(u, v) = (j + 0.5, i + 0.5)``.
    """
    height, width = check_size(height, width)
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    lon = np.pi * (2.0 * u / width - 1.0)
    lat = np.pi * (v / height - 0.5)
    return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=-1)


def pixel_directions(height: int, width: int) -> np.ndarray:
    """Unit directions of all pixel centres, float64 [H, W, 3] (cached per size, read-only)."""
    return _pixel_directions(*check_size(height, width))


@lru_cache(maxsize=8)
def _pixel_directions(height: int, width: int) -> np.ndarray:
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    d = pixel_to_direction(u, v, height, width)
    d.setflags(write=False)
    return d


def spherical_resolution(height: int, width: int) -> int:
    """Table 1: the spherical resolution SR whose face count matches an H x W panorama.

    ``SR = log2(H) - 1`` (32x64 -> 4, ..., 512x1024 -> 8); other heights round to the nearest SR.
    """
    height, width = check_size(height, width)
    return check_level(max(0, int(round(np.log2(height))) - 1), "spherical resolution of the image")


def image_resolution(sr: int) -> tuple[int, int]:
    """Inverse of Table 1: the panorama size ``(H, W) = (2**(SR + 1), 2**(SR + 2))`` for ``sr``."""
    sr = check_level(sr, "sr")
    return 2 ** (sr + 1), 2 ** (sr + 2)


# --------------------------------------------------------------------------- exact point location


def _inside_score(d: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """min over the three edge planes of ``d . normalize(v_k x v_k+1)``; >= 0 inside the
    triangle."""
    scores = []
    for p, q in ((a, b), (b, c), (c, a)):
        n = np.cross(p, q)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        scores.append(np.einsum("...i,...i->...", d, n))
    return np.minimum(np.minimum(scores[0], scores[1]), scores[2])


@lru_cache(maxsize=1)
def _base_planes() -> np.ndarray:
    """Unit normals of the 3 edge planes of each base face, [20 * 3, 3] (face-major): the
    inside score of :func:`_inside_score` for all 20 faces is one matrix product."""
    v0, f0 = mesh.icosphere(0, "native")
    a, b, c = (v0[f0[:, k]] for k in range(3))
    n = np.stack([np.cross(a, b), np.cross(b, c), np.cross(c, a)], axis=1)  # [20, 3, 3]
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    _freeze(n)
    return n.reshape(60, 3)


@lru_cache(maxsize=16)
def _child_planes(level: int) -> np.ndarray:
    """For every face of ``level``, the normals of the planes through its inner edges that bound
    its corner children 0, 1, 2 (positive inside), float64 [F, 3, 3]; the centre child 3 is what
    none of them claims."""
    vertices = mesh.icosphere(level + 1, "native")[0]
    ab, bc, ca = (vertices[mesh.edge_midpoints(level)[:, k]] for k in range(3))
    planes = np.stack([np.cross(ab, ca), np.cross(bc, ab), np.cross(ca, bc)], axis=1)
    _freeze(planes)
    return planes


def locate(directions: np.ndarray, level: int) -> np.ndarray:
    """The face of ``level`` whose spherical triangle contains each direction, int64 [N].

    Exact, by descent of the hierarchy: the best of the 20 base faces, then at each level three
    sign tests against the planes of the parent's inner edges pick one of its 4 children (the
    children of a face tile its spherical triangle exactly). Directions on a shared edge or vertex
    go to one of the faces that contain them. ``directions`` is [N, 3] (any non-zero length).
    """
    level = check_level(level)
    d = check_directions(directions)
    if d.ndim != 2:
        raise ValueError(f"directions must have shape [N, 3], got {list(d.shape)}")
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    if len(d) <= _LOCATE_BLOCK:
        return _locate_block(d, level)
    # blocks keep the temporaries (60 base-plane scores per direction) small and in cache
    return np.concatenate(
        [_locate_block(d[i : i + _LOCATE_BLOCK], level) for i in range(0, len(d), _LOCATE_BLOCK)]
    )


_LOCATE_BLOCK = 1 << 16


def _locate_block(d: np.ndarray, level: int) -> np.ndarray:
    """:func:`locate` of unit directions [N, 3]."""
    scores = d @ _base_planes().T  # [N, 60]: 3 edge planes per base face
    inside = np.minimum(np.minimum(scores[:, 0::3], scores[:, 1::3]), scores[:, 2::3])
    face = np.argmax(inside, axis=1)
    x, y, z = (np.ascontiguousarray(d[:, k]) for k in range(3))
    rows = np.arange(len(d))
    for lv in range(level):
        planes = _child_planes(lv).reshape(-1, 9)  # one gather per coefficient: no [N, 3, 3]
        s = np.stack(
            [
                planes[face, 3 * k] * x + planes[face, 3 * k + 1] * y + planes[face, 3 * k + 2] * z
                for k in range(3)
            ],
            axis=1,
        )
        best = np.argmax(s, axis=1)
        child = np.where(s[rows, best] > 0, best, 3)
        face = 4 * face + child
    return face.astype(np.int64)


def contains(
    directions: np.ndarray, faces: np.ndarray, level: int, tol: float = 1e-12
) -> np.ndarray:
    """Whether each direction [N, 3] lies in the spherical triangle of the matching face [N]
    (bool)."""
    d = check_directions(directions)
    vertices, tri = mesh.icosphere(check_level(level), "native")
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    a, b, c = (vertices[tri[faces, k]] for k in range(3))
    return _inside_score(d, a, b, c) >= -tol


# --------------------------------------------------------------------------- cached maps


def _freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


@lru_cache(maxsize=32)
def _center_pixels(level: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) of every face centre: float64 ``(u, v)`` [F]."""
    u, v = direction_to_pixel(mesh.face_centers(level), height, width)
    _freeze(u, v)
    return u, v


def _remap_maps(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps float32 [rows, 1024] into the padded image (one wrapped column each side,
    one row beyond each pole) for continuous pixel coordinates; entries past ``len(u)`` are
    padding."""
    n = len(u)
    rows = max(1, -(-n // _REMAP_BLOCK))
    map_x = np.zeros(rows * _REMAP_BLOCK, np.float32)
    map_y = np.zeros(rows * _REMAP_BLOCK, np.float32)
    map_x[:n] = u - 0.5 + 1.0
    map_y[:n] = v - 0.5 + 1.0
    return map_x.reshape(rows, _REMAP_BLOCK), map_y.reshape(rows, _REMAP_BLOCK)


def _nearest_index(u: np.ndarray, v: np.ndarray, height: int, width: int) -> np.ndarray:
    """Flat index of the pixel that contains each continuous coordinate, int64."""
    col = np.floor(u).astype(np.int64) % width
    row = np.clip(np.floor(v).astype(np.int64), 0, height - 1)
    return row * width + col


@lru_cache(maxsize=32)
def _bilinear_maps(level: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    map_x, map_y = _remap_maps(*_center_pixels(level, height, width))
    _freeze(map_x, map_y)
    return map_x, map_y


@lru_cache(maxsize=32)
def _nearest_pixel(level: int, height: int, width: int) -> np.ndarray:
    """Flat index of the pixel containing each face centre, int64 [F]."""
    index = _nearest_index(*_center_pixels(level, height, width), height, width)
    _freeze(index)
    return index


def pixel_faces(level: int, height: int, width: int) -> np.ndarray:
    """The face of ``level`` containing each pixel centre, int64 [H, W] (cached, read-only)."""
    return _pixel_faces(check_level(level), *check_size(height, width))


@lru_cache(maxsize=32)
def _pixel_faces(level: int, height: int, width: int) -> np.ndarray:
    faces = locate(pixel_directions(height, width).reshape(-1, 3), level).reshape(height, width)
    _freeze(faces)
    return faces


@lru_cache(maxsize=32)
def _barycentric(level: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel: the 3 vertices of its face, int64 [HW, 3], and its barycentric weights
    float64 [HW, 3] (of the ray's hit on the flat triangle; non-negative, summing to 1)."""
    faces = _pixel_faces(level, height, width).reshape(-1)
    vertices, tri = mesh.icosphere(level, "native")
    corner = tri[faces]
    basis = np.transpose(vertices[corner], (0, 2, 1))  # [N, 3 (xyz), 3 (corners)]
    w = np.linalg.solve(basis, pixel_directions(height, width).reshape(-1, 3, 1))[..., 0]
    w = np.clip(w, 0.0, None)
    w /= w.sum(axis=1, keepdims=True)
    _freeze(corner, w)
    return corner, w


@lru_cache(maxsize=8)
def _vertex_average(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Incidence of faces on vertices: flat vertex index [3F] and 1 / valence per vertex [V]."""
    vertices, faces = mesh.icosphere(level, "native")
    flat = faces.reshape(-1)
    inv = 1.0 / np.bincount(flat, minlength=len(vertices))
    _freeze(inv)
    return flat, inv


# --------------------------------------------------------------------------- resampling


@lru_cache(maxsize=32)
def _subface_permutation(
    level: int, tr: int, labelling: str
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(order, inverse)`` of :func:`sphgnn.mesh.subface_order`, or ``None`` for the plain index
    order."""
    order = mesh.subface_order(
        level, tr, labelling
    ).copy()  # private and writable: torch indexes with it
    if np.array_equal(order, np.arange(len(order))):
        return None
    inverse = np.empty_like(order)
    inverse[order] = np.arange(len(order))
    return order, inverse


def pack_subfaces(values, tr: int, labelling: str = mesh.DEFAULT_LABELLING):
    """``[..., 20 * 4**(MR + TR), C] -> [..., 20 * 4**MR, 4**TR * C]`` (numpy array or torch
    tensor).

    Feature ``s * C + c`` of face ``f`` is channel ``c`` of its sub-face ``s`` in the frame of ``f``
    under ``labelling`` (:func:`sphgnn.mesh.subface_order`): pass the model's labelling. With
    ``"native"`` sub-face ``s`` is descendant ``f * 4**TR + s`` and packing is a plain reshape.
    """
    tr = check_level(tr, "tr")
    *lead, n, c = values.shape
    if n % (20 * 4**tr):
        raise ValueError(f"values has {n} faces, not a multiple of 20 * 4**tr = {20 * 4**tr}")
    perm = (
        _subface_permutation(level_of_faces(n // 4**tr), tr, mesh.check_labelling(labelling))
        if tr
        else None
    )
    if perm is not None:
        values = values[..., perm[0], :]  # numpy and torch alike
    return values.reshape(*lead, n // 4**tr, 4**tr * c)


def unpack_subfaces(values, tr: int, labelling: str = mesh.DEFAULT_LABELLING):
    """Inverse of :func:`pack_subfaces`: ``[..., F_MR, 4**TR * C] -> [..., F_MR * 4**TR, C]``."""
    tr = check_level(tr, "tr")
    *lead, n, k = values.shape
    if k % 4**tr:
        raise ValueError(f"values has {k} features per face, not a multiple of 4**tr = {4**tr}")
    out = values.reshape(*lead, n * 4**tr, k // 4**tr)
    perm = (
        _subface_permutation(level_of_faces(n), tr, mesh.check_labelling(labelling)) if tr else None
    )
    return out if perm is None else out[..., perm[1], :]


def _check_mode(mode: str, allowed: tuple[str, ...]) -> None:
    if mode not in allowed:
        raise ValueError(f"mode must be {' or '.join(repr(m) for m in allowed)}, got {mode!r}")


def _sample(
    img: np.ndarray,
    maps: tuple[np.ndarray, np.ndarray] | None,
    index: np.ndarray | None,
    count: int,
) -> np.ndarray:
    """Sample ``img`` [H, W, C] with remap maps (bilinear) or a flat pixel index (nearest): float32
    [count, C]."""
    height, width, channels = img.shape
    if index is not None:
        return img.reshape(height * width, channels)[index].astype(np.float32)
    return _remap_bilinear(img.astype(np.float32, copy=False), *maps)[:count]


def sample_pixels(
    image: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    mode: Literal["bilinear", "nearest"] = "bilinear",
) -> np.ndarray:
    """Sample an equirectangular image at continuous pixel coordinates ``u``, ``v`` [N] (as
    :func:`direction_to_pixel` gives them, pixel ``(i, j)`` centred at ``(j + 0.5, i + 0.5)``):
    project once, sample several images (a colour and its depth) at the same points.

    Same rules as :func:`equirect_to_sphere`. Returns float32 [N, C], or [N] for a 2-D image.
    """
    image = check_image(image)
    _check_mode(mode, ("bilinear", "nearest"))
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    if u.ndim != 1 or u.shape != v.shape:
        raise ValueError(f"u and v must be [N] alike, got {list(u.shape)} and {list(v.shape)}")
    return _sample_at(image, u, v, mode)


def _sample_at(image: np.ndarray, u: np.ndarray, v: np.ndarray, mode: str) -> np.ndarray:
    """:func:`sample_pixels` on a checked image and float64 ``u``, ``v`` [N]."""
    height, width = image.shape[:2]
    img = image[..., None] if image.ndim == 2 else image
    if mode == "nearest":
        out = _sample(img, None, _nearest_index(u, v, height, width), len(u))
    else:
        out = _sample(img, _remap_maps(u, v), None, len(u))
    return out[:, 0] if image.ndim == 2 else out


def sample_directions(
    image: np.ndarray, directions: np.ndarray, mode: Literal["bilinear", "nearest"] = "bilinear"
) -> np.ndarray:
    """Sample an equirectangular image at arbitrary directions [..., 3] (no caching):
    :func:`direction_to_pixel`, then :func:`sample_pixels`.

    Same rules as :func:`equirect_to_sphere` (bilinear wraps the seam and the poles; nearest takes
    the containing pixel). Returns float32 [..., C], or [...] for a 2-D image.
    """
    image = check_image(image)
    _check_mode(mode, ("bilinear", "nearest"))
    d = check_directions(directions)
    u, v = direction_to_pixel(d.reshape(-1, 3), *image.shape[:2])
    out = _sample_at(image, u, v, mode)  # the image checked once, above
    return out.reshape(*d.shape[:-1], *out.shape[1:])


def equirect_to_sphere(
    image: np.ndarray,
    level: int,
    mode: Literal["bilinear", "nearest"] = "bilinear",
    tr: int = 0,
    labelling: str = mesh.DEFAULT_LABELLING,
) -> np.ndarray:
    """Sample an equirectangular panorama at the face centres of the icosphere.

    Args:
        image: [H, W] or [H, W, C] with ``W == 2 * H``; uint8, uint16, float32 or float64; finite.
        level: icosphere level (the mesh resolution MR when ``tr > 0``).
        mode: ``"bilinear"`` (colour; wraps across the seam and over the poles, weights quantised
            to 1/32 pixel by OpenCV) or ``"nearest"`` (depth: the pixel that contains the centre).
        tr: triangle resolution. With ``tr > 0`` the image is sampled at level ``level + tr`` and
            packed by :func:`pack_subfaces` in the frames of ``labelling`` (the model's).

    Returns:
        float32 [20 * 4**level, 4**tr * C], or [20 * 4**level] for a 2-D image with ``tr == 0``.
    """
    image = check_image(image)
    level = check_level(level)
    tr = check_level(tr, "tr", max_level=mesh.MAX_LEVEL - level)
    _check_mode(mode, ("bilinear", "nearest"))
    height, width = image.shape[:2]
    flat = image.ndim == 2
    img = image[..., None] if flat else image
    sr = level + tr
    if mode == "nearest":
        out = _sample(img, None, _nearest_pixel(sr, height, width), mesh.num_faces(sr))
    else:
        out = _sample(img, _bilinear_maps(sr, height, width), None, mesh.num_faces(sr))
    if tr:
        return pack_subfaces(out, tr, labelling)
    return out[:, 0] if flat else out


def _remap_bilinear(img: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """cv2.remap of [H, W, C] float32 with a wrapped column on each side and a row past each
    pole."""
    height, width, channels = img.shape
    half = width // 2
    padded = np.empty((height + 2, width + 2, channels), np.float32)
    padded[1:-1, 1:-1] = img
    padded[0, 1:-1] = np.roll(img[0], half, axis=0)  # across the north pole: longitude + pi
    padded[-1, 1:-1] = np.roll(img[-1], half, axis=0)
    padded[:, 0] = padded[:, -2]
    padded[:, -1] = padded[:, 1]
    out = []
    for start in range(0, channels, 4):  # cv2.remap handles at most 4 channels at a time
        chunk = np.ascontiguousarray(padded[..., start : start + 4])
        res = cv2.remap(chunk, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out.append(res.reshape(-1, chunk.shape[2]))
    return np.concatenate(out, axis=1) if len(out) > 1 else out[0]


def sphere_to_equirect(
    values: np.ndarray,
    height: int,
    width: int,
    mode: Literal["nearest", "smooth"] = "nearest",
) -> np.ndarray:
    """Render a sphere signal as an equirectangular panorama.

    Args:
        values: [F] or [F, C] with ``F = 20 * 4**level``.
        height, width: output size, ``width == 2 * height``.
        mode: ``"nearest"`` (the paper: every pixel takes the value of the face that contains it,
            located exactly) or ``"smooth"`` (barycentric interpolation, inside that face, of vertex
            values that average the faces around each vertex; continuous everywhere).

    Returns:
        [H, W] or [H, W, C], float32 for ``"smooth"``, the dtype of ``values`` for ``"nearest"``.
    """
    values = np.asarray(values)
    if values.ndim not in (1, 2):
        raise ValueError(f"values must have shape [F] or [F, C], got {list(values.shape)}")
    level = level_of_faces(values.shape[0])
    height, width = check_size(height, width)
    _check_mode(mode, ("nearest", "smooth"))
    flat = values.ndim == 1
    vals = values[:, None] if flat else values
    if mode == "nearest":
        out = vals[_pixel_faces(level, height, width).reshape(-1)]
    else:
        incidence, inv_valence = _vertex_average(level)
        per_corner = np.repeat(vals.astype(np.float64), 3, axis=0)
        vertex = (
            np.stack(
                [
                    np.bincount(incidence, per_corner[:, c], len(inv_valence))
                    for c in range(vals.shape[1])
                ],
                1,
            )
            * inv_valence[:, None]
        )
        corner, w = _barycentric(level, height, width)
        out = np.einsum("nk,nkc->nc", w, vertex[corner]).astype(np.float32)
    out = out.reshape(height, width, -1)
    return out[..., 0] if flat else out


# --------------------------------------------------------------------------- linear maps as taps
#
# The maps between an equirectangular grid and the faces of a level, written as fixed-width tap
# tables: output row ``n`` is ``sum_k weight[n, k] * input[index[n, k]]``. Every row's weights are
# non-negative and sum to 1, so a constant stays constant. The fusion layers
# (:mod:`sphgnn.nn.exchange`) register them as buffers.


def bilinear_taps(directions: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear sampling of an ``height x width`` grid at ``directions`` [..., 3] as 4 taps: flat
    pixel index int64 [..., 4] and weight float64 [..., 4].

    The rules of :func:`equirect_to_sphere`'s bilinear mode: the seam wraps, and a tap beyond a
    pole takes the pixel of the first (last) row across the pole (longitude + pi); weights are
    exact (not quantised as OpenCV's).
    """
    height, width = check_size(height, width)
    d = check_directions(directions)
    u, v = direction_to_pixel(d.reshape(-1, 3), height, width)
    x, y = u - 0.5, v - 0.5
    j0, i0 = np.floor(x), np.floor(y)
    fx, fy = x - j0, y - i0
    j0, i0 = j0.astype(np.int64), i0.astype(np.int64)
    index, weight = [], []
    for di, wy in ((0, 1.0 - fy), (1, fy)):
        for dj, wx in ((0, 1.0 - fx), (1, fx)):
            row, col = i0 + di, j0 + dj
            over = (row < 0) | (row >= height)  # across a pole: same latitude, longitude + pi
            col = np.where(over, col + width // 2, col) % width
            row = np.where(row < 0, 0, np.where(row >= height, height - 1, row))
            index.append(row * width + col)
            weight.append(wx * wy)
    shape = (*d.shape[:-1], 4)
    return np.stack(index, -1).reshape(shape), np.stack(weight, -1).reshape(shape)


def matching_depth(level: int, height: int, width: int) -> int:
    """Levels below ``level`` to the first one with at least as many faces as the grid has
    pixels (0 when ``level`` already has)."""
    depth = 0
    while mesh.num_faces(level + depth) < height * width and level + depth < mesh.MAX_LEVEL:
        depth += 1
    return depth


def grid_to_sphere_taps(
    level: int, height: int, width: int, depth: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Grid -> faces of ``level``: each face is the mean of bilinear samples at the centres of its
    ``4**depth`` descendants ``depth`` levels down (default :func:`matching_depth`, so that a fine
    grid is averaged rather than aliased). Index int64 [F, 4 * 4**depth], weight float64 (cached,
    read-only)."""
    level, (height, width) = check_level(level), check_size(height, width)
    depth = matching_depth(level, height, width) if depth is None else depth
    check_level(level + depth, "level + depth")
    return _grid_to_sphere_taps(level, height, width, depth)


@lru_cache(maxsize=32)
def _grid_to_sphere_taps(
    level: int, height: int, width: int, depth: int
) -> tuple[np.ndarray, np.ndarray]:
    index, weight = bilinear_taps(mesh.face_centers(level + depth), height, width)
    k = 4 ** (depth + 1)  # descendants of face f are the block [f 4^d, (f + 1) 4^d)
    index = np.ascontiguousarray(index.reshape(-1, k))
    weight = np.ascontiguousarray(weight.reshape(-1, k) / 4**depth)
    _freeze(index, weight)
    return index, weight


def sphere_to_grid_taps(
    level: int, height: int, width: int, samples: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Faces of ``level`` -> grid: each pixel is the mean of the faces that contain a ``samples x
    samples`` lattice of points inside it (``samples = 1``: the face of the pixel centre, as
    :func:`sphere_to_equirect`'s nearest mode; default: enough points to meet every face of a
    mesh finer than the grid, ``ceil(2 sqrt(F / (H W)))``). Index int64 [H * W, samples**2],
    weight float64 (cached, read-only)."""
    level, (height, width) = check_level(level), check_size(height, width)
    if samples is None:  # pixels near the equator are the largest: twice the mean spacing
        samples = max(1, int(np.ceil(2 * np.sqrt(mesh.num_faces(level) / (height * width)))))
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    return _sphere_to_grid_taps(level, height, width, samples)


@lru_cache(maxsize=32)
def _sphere_to_grid_taps(
    level: int, height: int, width: int, samples: int
) -> tuple[np.ndarray, np.ndarray]:
    offsets = (np.arange(samples) + 0.5) / samples  # the lattice inside the unit pixel
    v = np.arange(height)[:, None, None, None] + offsets[None, None, :, None]
    u = np.arange(width)[None, :, None, None] + offsets[None, None, None, :]
    d = pixel_to_direction(u, v, height, width).reshape(-1, 3)
    index = np.ascontiguousarray(locate(d, level).reshape(height * width, samples**2))
    weight = np.full(index.shape, 1.0 / samples**2)
    _freeze(index, weight)
    return index, weight


__all__ = [
    "RESOLUTION_TABLE",
    "bilinear_taps",
    "contains",
    "direction_to_pixel",
    "equirect_to_sphere",
    "grid_to_sphere_taps",
    "image_resolution",
    "locate",
    "matching_depth",
    "pack_subfaces",
    "sample_directions",
    "sample_pixels",
    "pixel_directions",
    "pixel_faces",
    "pixel_to_direction",
    "sphere_to_equirect",
    "sphere_to_grid_taps",
    "spherical_resolution",
    "unpack_subfaces",
]
