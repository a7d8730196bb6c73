"""Coarsening a user's mesh: a closed surface brought to the icosphere's subdivision connectivity,
so that it pools below its own resolution (its own mesh can only be refined, being level 0).

:func:`star_remesh` casts the icosphere's vertices from a centre onto the surface, for shapes
that are star-shaped around it (every ray from the centre leaves the surface once: convex shapes
and many organic ones); :func:`remesh_error` measures how far each level's surface lies from the
original, along the rays. Other meshes keep :class:`~sphgnn.nn.MeshPool` over any cluster
assignment (e.g. PyG's ``graclus``).
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from torch import Tensor

from . import mesh
from ._checks import check_level
from .graph import SphereHierarchy


def _trimesh(pos: Tensor, face: Tensor) -> trimesh.Trimesh:
    if pos.dim() != 2 or pos.size(1) != 3 or face.dim() != 2 or face.size(0) != 3:
        raise ValueError(
            f"pos must be [V, 3] and face [3, F] (PyG's layout), got {list(pos.shape)} and "
            f"{list(face.shape)}"
        )
    return trimesh.Trimesh(
        pos.detach().cpu().double().numpy(), face.t().cpu().numpy(), process=False
    )


def ray_distances(origin: np.ndarray, directions: np.ndarray, triangles: np.ndarray) -> list:
    """For each ray from ``origin`` [3] along unit ``directions`` [R, 3], the sorted distances at
    which it crosses the triangles [F, 3, 3] (Moller-Trumbore; a crossing through a shared edge
    or vertex counted once). Costs ``R x F`` tests, in chunks of a few million."""
    v0 = triangles[:, 0]
    e1, e2 = triangles[:, 1] - v0, triangles[:, 2] - v0
    s = origin - v0
    q = np.cross(s, e1)
    chunk = max(1, 2_000_000 // max(1, len(triangles)))
    found = []
    for start in range(0, len(directions), chunk):
        d = directions[start : start + chunk]
        p = np.cross(d[:, None, :], e2[None])
        det = np.einsum("fi,rfi->rf", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        u = np.einsum("fi,rfi->rf", s, p) * inv
        v = (d @ q.T) * inv
        t = np.einsum("fi,fi->f", e2, q)[None] * inv
        eps = 1e-9
        hit = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > eps)
        for row, mask in zip(t, hit):
            values = np.sort(row[mask])
            keep = np.concatenate([[True], np.diff(values) > 1e-7 * np.maximum(values[1:], 1.0)])
            found.append(values[keep] if values.size else values)
    return found


def star_remesh(
    pos: Tensor,
    face: Tensor,
    max_level: int,
    centre: Tensor | None = None,
    labelling: str = mesh.DEFAULT_LABELLING,
) -> SphereHierarchy:
    """The :class:`~sphgnn.graph.SphereHierarchy` of levels ``0 .. max_level`` whose vertices
    (``pos``, the one geometry of every level) are the icosphere's directions cast from
    ``centre`` (default: the mesh's centre of mass) onto the closed surface ``pos`` [V, 3],
    ``face`` [3, F].

    Raises ``ValueError`` when the surface is not star-shaped around ``centre``: a ray that leaves
    it more than once, or never, is named.
    """
    surface = _trimesh(pos, face)
    origin = (
        np.asarray(surface.center_mass, dtype=np.float64)
        if centre is None
        else centre.detach().cpu().double().numpy().reshape(3)
    )
    hierarchy = SphereHierarchy(check_level(max_level, "max_level"), labelling)
    directions = hierarchy.pos.double().numpy()
    crossings = ray_distances(origin, directions, surface.triangles)
    counts = np.array([len(c) for c in crossings])
    if counts.min() != 1 or counts.max() != 1:
        ray = int(np.argmax(counts != 1))
        raise ValueError(
            f"the mesh is not star-shaped around {origin.round(4).tolist()}: the ray along "
            f"{directions[ray].round(4).tolist()} leaves the surface {counts[ray]} times (once "
            "expected); pass another centre, or pool by a cluster assignment instead"
        )
    vertices = origin + directions * np.array([c[0] for c in crossings])[:, None]
    hierarchy.pos = torch.from_numpy(vertices.astype(np.float32))
    hierarchy.project = False  # face centres are the cast surface's centroids, not on a sphere
    hierarchy.remesh_centre = torch.from_numpy(origin[None])
    return hierarchy


def remesh_error(pos: Tensor, face: Tensor, hierarchy: SphereHierarchy, level: int) -> dict:
    """How far ``level``'s surface of a :func:`star_remesh` hierarchy lies from the original
    surface, along the rays from its centre through every original vertex (the radial
    deviation): mean and largest, and both over the original's bounding-box diagonal."""
    original = _trimesh(pos, face)
    levelled = trimesh.Trimesh(
        hierarchy.pos.double().numpy(), hierarchy[f"face_{level}"].t().numpy(), process=False
    )
    centre = hierarchy.remesh_centre.double().numpy().reshape(3)
    offsets = original.vertices - centre
    radius = np.linalg.norm(offsets, axis=1)
    directions = offsets / radius[:, None]
    crossings = ray_distances(centre, directions, levelled.triangles)
    reached = np.array([c[0] if len(c) else np.nan for c in crossings])
    distance = np.abs(reached - radius)[np.isfinite(reached)]
    diagonal = float(np.linalg.norm(original.extents))
    return {
        "mean": float(distance.mean()),
        "max": float(distance.max()),
        "mean_relative": float(distance.mean() / diagonal),
        "max_relative": float(distance.max() / diagonal),
    }


__all__ = ["ray_distances", "remesh_error", "star_remesh"]
