"""Depth as 3-D points (supplementary, "Spherical Mesh To 3D Point Cloud") and coloured PLY files.

Depth is range: a point is its unit direction times its depth. Points are in the frame of
:mod:`sphgnn.sampling` (``+x`` forward, ``+y`` right, ``+z`` down, so **up is -z**). With
``z_up=True`` they are turned 180 degrees about ``x`` into ``(x, -y, -z)`` (up is ``+z``), the
convention most viewers expect; the PLY header says which frame it holds.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import mesh
from ._checks import check_size, level_of_faces
from ._io import atomic_write_bytes
from .sampling import pixel_directions


def _frame(points: np.ndarray, z_up: bool) -> np.ndarray:
    return points * np.array([1.0, -1.0, -1.0]) if z_up else points


def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def sphere_to_points(
    depth: np.ndarray, colors: np.ndarray | None = None, z_up: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Face depths [F] (``F = 20 * 4**level``) -> points float64 [N, 3] at the face centres.

    Faces with depth ``<= 0`` or non-finite are dropped; ``colors`` [F, 3] (uint8, or float in
    0..1) are returned for the kept faces as uint8 [N, 3].
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 1:
        raise ValueError(f"depth must have shape [F], got {list(depth.shape)}")
    centers = mesh.face_centers(level_of_faces(len(depth), "depth"))
    keep = _valid(depth)
    points = _frame(centers[keep] * depth[keep, None], z_up)
    return points, None if colors is None else _as_rgb8(colors, len(depth), "colors")[keep]


def equirect_to_points(
    depth: np.ndarray, colors: np.ndarray | None = None, z_up: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Equirectangular range depth [H, W] -> points float64 [N, 3] at the pixel centres.

    Pixels with depth ``<= 0`` or non-finite are dropped; ``colors`` [H, W, 3] follow the kept
    pixels.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must have shape [H, W], got {list(depth.shape)}")
    check_size(*depth.shape)
    keep = _valid(depth)
    directions = pixel_directions(*depth.shape)
    points = _frame(directions[keep] * depth[keep, None], z_up)
    if colors is None:
        return points, None
    colors = np.asarray(colors)
    if colors.shape[:2] != depth.shape:
        raise ValueError(
            f"colors must have shape {list(depth.shape)} + [3], got {list(colors.shape)}"
        )
    return points, _as_rgb8(colors.reshape(-1, colors.shape[-1]), depth.size, "colors")[
        keep.reshape(-1)
    ]


def _as_rgb8(colors: np.ndarray, count: int, name: str) -> np.ndarray:
    colors = np.asarray(colors)
    if colors.shape != (count, 3):
        raise ValueError(f"{name} must have shape [{count}, 3], got {list(colors.shape)}")
    if colors.dtype == np.uint8:
        return colors
    if colors.dtype.kind == "f":
        return (np.clip(colors, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    raise TypeError(f"{name} must be uint8 or float in 0..1, got {colors.dtype}")


def ply_bytes(points: np.ndarray, colors: np.ndarray | None = None, z_up: bool = False) -> bytes:
    """Points [N, 3] (and uint8 colours [N, 3]) as a binary little-endian PLY file's bytes:
    float32 ``x y z`` in metres (the header says so, and the up axis), then ``red green blue
    alpha`` (alpha 255).

    ``z_up`` only records the frame in the header comment: pass the same value that produced the
    points.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape [N, 3], got {list(points.shape)}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
    vertices = np.empty(len(points), dtype=fields)
    vertices["x"], vertices["y"], vertices["z"] = points.T
    if colors is not None:
        rgb = _as_rgb8(colors, len(points), "colors")
        vertices["red"], vertices["green"], vertices["blue"] = rgb.T
        vertices["alpha"] = 255
    kind = {"<f4": "float", "u1": "uchar"}
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment sphgnn point cloud, metres, up axis {'+z' if z_up else '-z'}",
        f"element vertex {len(points)}",
        *(f"property {kind[dtype]} {name}" for name, dtype in fields),
        "end_header",
    ]
    return ("\n".join(header) + "\n").encode() + vertices.tobytes()


def write_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    z_up: bool = False,
) -> Path:
    """Write :func:`ply_bytes` to ``path`` atomically (complete or not at all)."""
    return atomic_write_bytes(path, ply_bytes(points, colors, z_up))


__all__ = ["equirect_to_points", "ply_bytes", "sphere_to_points", "write_ply"]
