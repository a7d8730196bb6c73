"""The icosphere hierarchy: vertices, faces and edge-ordered 3-neighbourhoods (numpy only).

Everything below also holds for the subdivision hierarchy of any closed, manifold, consistently
wound triangle mesh (:func:`subdivision_levels`, :func:`half_edge_twins`): the icosphere is the
icosahedron's, with midpoints pushed to the unit sphere.

Layout (fixed for the whole package)
------------------------------------
* Level 0 is an icosahedron with a vertex at each pole (``z = +-1``), two rings of five vertices
  at ``z = +-1/sqrt(5)``; it is symmetric under rotations of 72 degrees about ``z``.
* Level ``l + 1`` splits every face ``(a, b, c)`` of level ``l`` at its edge midpoints
  ``ab, bc, ca`` (pushed to the unit sphere). The children of face ``i`` are faces ``4i .. 4i+3``:
  three corner children ``(a, ab, ca)``, ``(ab, b, bc)``, ``(ca, bc, c)`` (child ``j`` keeps parent
  vertex ``j`` at position ``j``) and the central child 3. Hence the descendants of face ``i`` at
  depth ``d`` are the contiguous block ``[i * 4**d, (i + 1) * 4**d)``.
* The vertices of level ``l`` are a prefix of those of level ``l + 1``; the new vertex of an edge is
  numbered by the edge's sorted vertex pair, so it does not depend on the labelling.
* Every face is wound counter-clockwise seen from outside (``(b - a) x (c - a)`` points outward).

Neighbour slots
---------------
``nbr[f, k]`` is the face across edge ``k`` of face ``f``, the edge from vertex ``k`` to vertex
``(k + 1) % 3``; ``rev[f, k]`` is the slot of ``f`` in that neighbour
(``nbr[nbr[f, k], rev[f, k]] == f``). Since every slot of a mesh convolution has its own weight, the
cyclic vertex order of each face matters. The labellings share vertices, faces and children and
differ only in that order:

Face ``f`` is the same triangle in all of them (the index layout is the native one: child ``j < 3``
of a face is the corner at its native vertex ``j``), so positions, sampling maps and pooling do not
depend on the labelling.

``"native"``
    Plain subdivision: the central child is ``(ab, bc, ca)``. Its edge 0 runs along the parent's
    edge 2 reversed, so from face to face slot 0 points in up to six directions (from level 5 on).
``"canonical"`` (the paper's)
    The central child is rotated to ``(bc, ca, ab)`` (its vertex ``k`` is the midpoint opposite
    parent vertex ``k``). By induction, edge ``k`` of every descendant of a base face is parallel to
    edge ``k`` of that base face for *upright* faces and anti-parallel for *inverted* ones (the
    central child flips the orientation, corner children keep it). Inside a base face this leaves
    two orientation classes, and slots are reciprocal: ``rev[f, k] == k`` whenever ``f`` and
    ``nbr[f, k]`` descend from the same base face. The frame's up still differs between base faces.
``"north"``
    Every face's order is chosen so that its frame's up is the closest of its six candidates to the
    local north (up is ``-z``, see :mod:`sphgnn.sampling`). The *frame up* of ``(v0, v1, v2)`` is
    the tangent direction from the midpoint of edge 0 to ``v2``; an *upright* face (apex up,
    class 0) has edge 0 at the bottom, an *inverted* one (class 1) has edge 0 at the top, and its up
    is the opposite direction. North then lies within about 30 degrees of every face's up, on every
    base face (:func:`north_deviation`). Pole rule: north is taken at the face centre; the faces
    around a pole vertex have that vertex (north pole, ``z = -1``) as apex, or the edge opposite it
    (south pole) on top. A centre within 1e-9 of a pole (never on the icosphere) would take ``+x``
    as its north.

Orientation classes
-------------------
An inverted face's stencil is its upright neighbour's turned by 180 degrees, so an odd filter with
one weight set changes sign between them; orientation-aware kernels keep one weight set per class.
:func:`orientation` gives the class of every face for each labelling: relative to the base face
for ``"canonical"`` and ``"native"``, relative to north for ``"north"``.

Sub-face packing
----------------
The ``4**TR`` descendants of a face are ordered in that face's frame (:func:`subface_order`): sample
``s`` with base-4 digits ``(k_1, .., k_TR)`` is child ``k_1`` (corner at frame vertex ``k_1``, or
the central child for 3), then child ``k_2`` of that, each child framed by the canonical rule from
its parent (``"native"``: by its own rule, so that its packing stays a plain reshape). Sample ``s``
therefore sits at the same place of every face's frame for every labelling.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ._checks import MAX_LEVEL, check_level

LABELLINGS = ("canonical", "native", "north")

DEFAULT_LABELLING = "north"
"""The slot frames of every default in the package (library, models and configs): north-aligned
frames, what the shipped configs train (the kernel x labelling ablation of docs/results.md sets
them against the others)."""

UP = np.array([0.0, 0.0, -1.0])
"""The up direction (north) of this package's axes: the top image row is ``z = -1``."""


def num_faces(level: int) -> int:
    """Number of faces ``20 * 4**level``."""
    return 20 * 4**level


def num_vertices(level: int) -> int:
    """Number of vertices ``10 * 4**level + 2``."""
    return 10 * 4**level + 2


def num_edges(level: int) -> int:
    """Number of undirected edges ``30 * 4**level``."""
    return 30 * 4**level


def check_labelling(labelling: object) -> str:
    if labelling not in LABELLINGS:
        raise ValueError(f"labelling must be one of {LABELLINGS}, got {labelling!r}")
    return str(labelling)


def _readonly(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.setflags(write=False)


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Level 0: 12 unit vertices (poles first), 20 outward-wound faces ordered by latitude band."""
    z = 1.0 / np.sqrt(5.0)
    r = 2.0 / np.sqrt(5.0)
    k = np.arange(5)
    upper = np.stack(
        [r * np.cos(2 * np.pi * k / 5), r * np.sin(2 * np.pi * k / 5), np.full(5, z)], 1
    )
    lower_lon = 2 * np.pi * k / 5 + np.pi / 5
    lower = np.stack([r * np.cos(lower_lon), r * np.sin(lower_lon), np.full(5, -z)], 1)
    vertices = np.concatenate([[[0.0, 0.0, 1.0]], upper, lower, [[0.0, 0.0, -1.0]]])
    u = 1 + k  # upper ring indices
    u1 = 1 + (k + 1) % 5
    d = 6 + k  # lower ring indices
    d1 = 6 + (k + 1) % 5
    faces = np.concatenate(
        [
            np.stack([np.zeros(5, int), u, u1], 1),  # north cap
            np.stack([u, d, u1], 1),  # upper band (pointing down)
            np.stack([u1, d, d1], 1),  # lower band (pointing up)
            np.stack([np.full(5, 11), d1, d], 1),  # south cap
        ]
    ).astype(np.int64)
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) > 0)
    return vertices, faces


def half_edge_twins(
    faces: np.ndarray, num_vertices: int | None = None, open_boundary: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair the half-edges of a manifold, consistently wound triangle mesh (closed, unless
    ``open_boundary``).

    Half-edge ``3 f + k`` runs from ``faces[f, k]`` to ``faces[f, (k + 1) % 3]``; its twin runs the
    other way in the face across that edge.

    Args:
        faces: int [F, 3] vertex indices.
        num_vertices: vertex count (default ``faces.max() + 1``).
        open_boundary: accept edges on one face only (a boundary): their twin is ``-1``.

    Returns:
        twin: int64 [3F], the opposite half-edge of each half-edge (``-1`` on a boundary).
        edge_id: int64 [3F], the undirected edge of each half-edge, numbered by sorted vertex pair.
        edge_vertices: int64 [E, 2], the sorted vertex pair of each undirected edge.

    Raises:
        ValueError: naming the first offending face or edge, if a face repeats a vertex, an edge
            lies on one face only (an open mesh), on more than two (non-manifold), or two faces
            run a shared edge the same way (inconsistent winding).
    """
    faces = np.asarray(faces)
    if (
        faces.ndim != 2
        or faces.shape[1] != 3
        or not np.issubdtype(faces.dtype, np.integer)
        or len(faces) == 0
    ):
        raise ValueError(
            f"faces must be a non-empty integer array [F, 3], got {faces.dtype} {list(faces.shape)}"
        )
    faces = faces.astype(np.int64)
    n = int(faces.max()) + 1 if num_vertices is None else int(num_vertices)
    if faces.min() < 0 or faces.max() >= n:
        raise ValueError(
            f"faces must index vertices 0..{n - 1}, got indices {faces.min()}..{faces.max()}"
        )
    bad = np.nonzero(
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    )[0]
    if len(bad):
        raise ValueError(
            f"face {bad[0]} {faces[bad[0]].tolist()} repeats a vertex (degenerate triangle)"
        )
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    keys = lo * n + hi
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    _, first_of, counts = np.unique(sorted_keys, return_index=True, return_counts=True)
    allowed = (counts == 2) | (open_boundary & (counts == 1))
    if not np.all(allowed):
        i = int(np.argmax(~allowed))
        half = order[first_of[i] : first_of[i] + counts[i]]
        a, b = int(lo[half[0]]), int(hi[half[0]])
        kind = (
            "open mesh: the edge lies on one face only"
            if counts[i] == 1
            else f"non-manifold: the edge lies on {counts[i]} faces"
        )
        raise ValueError(
            f"edge ({a}, {b}) of face(s) {sorted(set((half // 3).tolist()))}: {kind}; "
            "expected a closed 2-manifold (every edge on exactly two faces)"
        )
    paired = first_of[counts == 2]
    first, second = order[paired], order[paired + 1]
    same = start[first] == start[second]
    if np.any(same):
        i = int(np.argmax(same))
        raise ValueError(
            f"faces {int(first[i] // 3)} and {int(second[i] // 3)} both run edge "
            f"({int(start[first[i]])} -> {int(end[first[i]])}) the same way: the mesh is not "
            "consistently wound (orient it, e.g. trimesh.repair.fix_winding)"
        )
    twin = np.full_like(order, -1)
    twin[first] = second
    twin[second] = first
    edge_id = np.empty_like(order)
    edge_id[order] = np.repeat(np.arange(len(counts)), counts)
    edge_keys = sorted_keys[first_of]
    edge_vertices = np.stack([edge_keys // n, edge_keys % n], axis=1)
    return twin, edge_id, edge_vertices


@dataclass(frozen=True)
class Level:
    """One level of the icosphere hierarchy (all arrays read-only).

    On the icosphere (:func:`get_level`) the vertices are unit vectors, ``F = 20 * 4**l`` and the
    centres are unit directions; a level of another mesh (:func:`subdivision_levels`) has
    ``F = F_0 * 4**l`` faces and its centres are centroids.

    Attributes:
        level: subdivision level ``l``.
        labelling: ``"canonical"``, ``"native"`` or ``"north"``.
        vertices: float64 [V, 3].
        faces: int64 [F, 3], outward winding on the icosphere (another mesh's: its own).
        nbr: int64 [F, 3], face across edge ``k`` (from vertex ``k`` to ``k + 1``); ``-1`` on a
            boundary edge of an open mesh.
        rev: int64 [F, 3], slot of ``f`` in ``nbr[f, k]`` (``-1`` on a boundary edge).
        centers: float64 [F, 3], face centres (icosphere: ``normalize(a + b + c)``).
        edge_vertices: int64 [E, 2], the sorted vertex pair of each undirected edge.
        rotation: int64 [F], cyclic shift ``r`` with
            ``faces[f, k] == native_faces[f, (k + r) % 3]``.
        orientation: int8 [F], +1 upright, -1 inverted (see the module docstring).
    """

    level: int
    labelling: str
    vertices: np.ndarray
    faces: np.ndarray
    nbr: np.ndarray
    rev: np.ndarray
    centers: np.ndarray
    edge_vertices: np.ndarray
    rotation: np.ndarray
    orientation: np.ndarray


def subdivide(
    vertices: np.ndarray,
    faces: np.ndarray,
    project: bool = False,
    edges: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One 1-to-4 split of every face at its edge midpoints, in this module's native layout.

    Face ``(a, b, c)`` becomes faces ``4i .. 4i+3``: ``(a, ab, ca)``, ``(ab, b, bc)``,
    ``(ca, bc, c)`` and the central ``(ab, bc, ca)``; the old vertices are a prefix of the new ones
    and the midpoint of an edge is numbered by its sorted vertex pair. ``project`` pushes midpoints
    to the unit sphere. ``edges`` = ``(edge_id [F, 3], edge_vertices [E, 2])`` of
    :func:`half_edge_twins`, if known.

    Returns:
        vertices float64 [V + E, 3] and faces int64 [4F, 3].
    """
    if edges is None:
        _, edge_id, edge_vertices = half_edge_twins(faces, len(vertices))
        edges = edge_id.reshape(-1, 3), edge_vertices
    edge_id, edge_vertices = edges
    mid = vertices[edge_vertices[:, 0]] + vertices[edge_vertices[:, 1]]
    mid = mid / np.linalg.norm(mid, axis=1, keepdims=True) if project else 0.5 * mid
    a, b, c = faces.T
    ab, bc, ca = (len(vertices) + edge_id).T
    children = [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    return np.concatenate([vertices, mid]), np.stack(
        [np.stack(t, axis=1) for t in children], axis=1
    ).reshape(-1, 3)


def slot_tables(twin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(nbr, rev)`` int64 [F, 3] of the half-edge twins [3F] (:func:`half_edge_twins`): the face
    across each edge and its slot there, ``-1`` for both on a boundary edge."""
    twin = np.asarray(twin).reshape(-1, 3)
    boundary = twin < 0
    return np.where(boundary, -1, twin // 3), np.where(boundary, -1, twin % 3)


def shift_slots(table: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Each row ``f`` of ``table`` [F, 3] (a face's vertices, or anything per slot) started at
    its column ``shift[f]`` (0..2), the cyclic order kept."""
    return np.take_along_axis(table, (np.arange(3) + np.asarray(shift)[:, None]) % 3, axis=1)


def _native_level(
    vertices: np.ndarray, faces: np.ndarray, open_boundary: bool = False
) -> tuple[np.ndarray, ...]:
    """vertices, faces, edge_id [F, 3], edge_vertices [E, 2], nbr, rev of one native level
    (read-only); with ``open_boundary`` a boundary slot has ``nbr == rev == -1``."""
    twin, edge_id, edge_vertices = half_edge_twins(faces, len(vertices), open_boundary)
    edge_id = edge_id.reshape(-1, 3)
    nbr, rev = slot_tables(twin)
    _readonly(vertices, faces, edge_id, edge_vertices, nbr, rev)
    return vertices, faces, edge_id, edge_vertices, nbr, rev


@lru_cache(maxsize=None)
def _native(level: int) -> tuple[np.ndarray, ...]:
    """Native subdivision of the icosahedron (see :func:`_native_level`)."""
    if level == 0:
        return _native_level(*_icosahedron())
    return _native_child_level(_native(level - 1), project=True)


def _native_child_level(
    native: tuple[np.ndarray, ...], project: bool, open_boundary: bool = False
) -> tuple[np.ndarray, ...]:
    """The :func:`_native_level` arrays of the subdivision of a native level."""
    vertices, faces, edge_id, edge_vertices = native[:4]
    return _native_level(
        *subdivide(vertices, faces, project, edges=(edge_id, edge_vertices)), open_boundary
    )


def _child_rotations(rot: np.ndarray, central: int = 1) -> np.ndarray:
    """Shifts [..., 4] of the children of faces with shifts ``rot`` [...]: the corner children keep
    the parent's, the central child adds ``central`` (1: the canonical rule, 0: the native one)."""
    return np.stack([rot, rot, rot, (central + rot) % 3], axis=-1)


def canonical_rotation(level: int, num_base_faces: int = 20) -> np.ndarray:
    """Cyclic shift ``r[f]`` in 0..2 with
    ``canonical_faces[f, k] == native_faces[f, (k + r[f]) % 3]``.

    Canonical subdivision of ``(p0, p1, p2)`` has the corner children of native subdivision (child
    ``j`` keeps ``p_j`` at position ``j``) and the central child ``(p1p2, p2p0, p0p1)``. Written
    against the native faces this is a shift of ``r[parent]`` for the corner children and
    ``(1 + r[parent]) % 3`` for the central one.
    """
    check_level(level)
    rot = np.zeros(num_base_faces, dtype=np.int64)
    for _ in range(level):
        rot = _child_rotations(rot).reshape(-1)
    return rot


def _tangent(vectors: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Components of ``vectors`` [..., 3] in the tangent planes of unit ``normals`` [..., 3]."""
    return vectors - np.einsum("...i,...i->...", vectors, normals)[..., None] * normals


def local_north(centers: np.ndarray) -> np.ndarray:
    """Unit direction of ``UP`` in the tangent planes of unit normals ``centers`` [N, 3] (on the
    sphere: the face directions); ``+x`` where the plane is within 1e-9 of horizontal (a pole)."""
    north = _tangent(np.broadcast_to(UP, centers.shape), centers)
    norm = np.linalg.norm(north, axis=-1, keepdims=True)
    fallback = _tangent(np.broadcast_to([1.0, 0.0, 0.0], centers.shape), centers)
    north = np.where(norm > 1e-9, north, fallback)
    return north / np.linalg.norm(north, axis=-1, keepdims=True)


def _unit_centroids(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    centers = vertices[faces].sum(axis=1)
    return centers / np.linalg.norm(centers, axis=1, keepdims=True)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals of flat triangles by their winding, float64 [F, 3]."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def frame_up(
    vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None
) -> np.ndarray:
    """Unit tangent direction from the midpoint of edge 0 to vertex 2 of each face, [F, 3].

    Tangent to ``normals`` [F, 3]; default the unit centroid directions (the icosphere's tangent
    planes).
    """
    tri = vertices[faces]
    normals = _unit_centroids(vertices, faces) if normals is None else normals
    up = _tangent(tri[:, 2] - 0.5 * (tri[:, 0] + tri[:, 1]), normals)
    return up / np.linalg.norm(up, axis=1, keepdims=True)


def north_frames(
    vertices: np.ndarray, native_faces: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Shift [F] and orientation [F] (+1 apex up, -1 edge up) of the north-aligned labelling of any
    faces [F, 3] (``normals`` [F, 3]: their planes): face ``f``'s slots start at its vertex
    ``shift[f]``, so that its frame's up (or its opposite, for class -1) lies closest to the
    local north (:data:`UP` in the face's plane)."""
    north = local_north(normals)
    cos = np.stack(
        [
            np.einsum(
                "ij,ij->i", frame_up(vertices, np.roll(native_faces, -r, axis=1), normals), north
            )
            for r in range(3)
        ],
        axis=1,
    )  # [F, 3]: frame up of each shift against north
    candidates = np.concatenate([cos, -cos], axis=1)  # upright shifts 0..2, inverted shifts 0..2
    best = np.argmax(candidates, axis=1)
    return best % 3, np.where(best < 3, 1, -1).astype(np.int8)


def frame_deviation(
    vertices: np.ndarray, faces: np.ndarray, orientation: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """Signed angle (degrees) from each face's up to the local north in its plane, float64 [F],
    for any faces [F, 3] in their slot frames with ``orientation`` [F] (+1 / -1) and unit
    ``normals`` [F, 3] (the planes).

    A face's up is :func:`frame_up` for upright faces and its opposite for inverted ones; the
    angle is positive counter-clockwise seen from the side the normal points to.
    """
    up = frame_up(vertices, faces, normals) * np.asarray(orientation)[:, None]
    north = local_north(normals)
    sin = np.einsum("ij,ij->i", np.cross(up, north), normals)
    return np.degrees(np.arctan2(sin, np.einsum("ij,ij->i", up, north)))


def north_deviation(level: int, labelling: str = DEFAULT_LABELLING) -> np.ndarray:
    """:func:`frame_deviation` of the icosphere's faces of ``level`` in ``labelling``
    (:func:`orientation`), seen from outside the sphere."""
    lv = get_level(level, labelling)
    return frame_deviation(lv.vertices, lv.faces, lv.orientation, lv.centers)


def get_level(level: int, labelling: str = DEFAULT_LABELLING) -> Level:
    """The icosphere of ``level`` with its neighbourhoods, built once per process and cached.

    Both labellings share vertices and the face layout (face ``f`` is the same triangle); they
    differ only in the cyclic order of each face's vertices, hence in the slot of each neighbour.
    """
    return _get_level(check_level(level), check_labelling(labelling))


@lru_cache(maxsize=None)
def _get_level(level: int, labelling: str) -> Level:
    vertices, faces = _native(level)[:2]
    return _label(_native(level), level, labelling, _unit_centroids(vertices, faces), 20)


def _label(
    native: tuple[np.ndarray, ...],
    level: int,
    labelling: str,
    normals: np.ndarray,
    num_base_faces: int,
    centers: np.ndarray | None = None,
) -> Level:
    """One level in ``labelling`` from its native arrays; ``normals`` are the tangent planes of
    north."""
    vertices, faces, _, edge_vertices, nbr, rev = native
    orient = _base_orientation(level, num_base_faces)
    if labelling == "north":
        rot, orient = north_frames(vertices, faces, normals)
    elif labelling == "canonical":
        rot = canonical_rotation(level, num_base_faces)
    else:
        rot = np.zeros(len(faces), dtype=np.int64)
    if rot.any():
        faces, nbr, rev = (shift_slots(a, rot) for a in (faces, nbr, rev))
        rev = np.where(nbr < 0, -1, (rev - rot[nbr]) % 3)  # a boundary slot stays empty
    centers = _unit_centroids(vertices, faces) if centers is None else centers
    _readonly(faces, nbr, rev, centers, rot, orient)
    return Level(level, labelling, vertices, faces, nbr, rev, centers, edge_vertices, rot, orient)


def subdivision_levels(
    vertices: np.ndarray,
    faces: np.ndarray,
    max_level: int,
    labelling: str = DEFAULT_LABELLING,
    project: bool = False,
    open_boundary: bool = False,
) -> list[Level]:
    """Levels ``0 .. max_level`` of 1-to-4 subdivisions of any closed triangle mesh
    (:func:`subdivide`), or with ``open_boundary`` of a mesh with holes or borders.

    The layout, labellings and orientation classes are those of the icosphere: children of face
    ``i`` are faces ``4i .. 4i+3``; ``"canonical"`` frames follow each base face, ``"north"``
    frames point their up to ``UP`` (``-z``) in each face's plane (the plane's normal is the face
    normal, or the centre direction with ``project``). ``project`` puts new vertices on the unit
    sphere (the icosphere is ``subdivision_levels(*icosphere(0, "native"), l, project=True)``).
    On an open mesh a boundary slot holds ``nbr == rev == -1`` at every level: subdivision splits
    each boundary edge in two, so level ``l`` has ``2**l`` times the boundary slots of level 0.

    Raises:
        ValueError: a mesh that is not closed (unless ``open_boundary``), manifold and
            consistently wound, naming the edge.
    """
    check_level(max_level, "max_level")
    labelling = check_labelling(labelling)
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be [V, 3], got {list(vertices.shape)}")
    faces = np.asarray(faces, dtype=np.int64)
    levels, native = [], _native_level(vertices.copy(), faces.copy(), open_boundary)
    for level in range(max_level + 1):
        if level:
            native = _native_child_level(native, project, open_boundary)
        v, f = native[:2]
        normals = _unit_centroids(v, f) if project else face_normals(v, f)
        centers = None if project else v[f].mean(axis=1)
        levels.append(_label(native, level, labelling, normals, len(faces), centers))
    return levels


def icosphere(level: int, labelling: str = DEFAULT_LABELLING) -> tuple[np.ndarray, np.ndarray]:
    """Vertices float64 [10 * 4**level + 2, 3] on the unit sphere and faces int64
    [20 * 4**level, 3].

    Levels 0..9. Children of face ``i`` are faces ``4i .. 4i+3`` of the next level; coarse vertices
    are a prefix of fine ones; winding is outward. ``labelling`` picks the cyclic vertex order of
    each face (see the module docstring). The arrays are cached and read-only: copy before editing.
    """
    lv = get_level(level, labelling)
    return lv.vertices, lv.faces


def neighbours(level: int, labelling: str = DEFAULT_LABELLING) -> tuple[np.ndarray, np.ndarray]:
    """Edge-ordered 3-neighbourhoods ``(nbr, rev)``, int64 [F, 3] each.

    ``nbr[f, k]`` is the face across edge ``k`` of face ``f`` and ``rev[f, k]`` its reverse slot:
    ``nbr[nbr[f, k], rev[f, k]] == f``.
    """
    lv = get_level(level, labelling)
    return lv.nbr, lv.rev


def edge_midpoints(level: int) -> np.ndarray:
    """Vertex index (at ``level + 1``) of the midpoint of native edges 0, 1, 2 of each face, int64
    [F, 3].

    With native faces ``(a, b, c)`` these are ``ab, bc, ca``: the corner children ``4f + j`` are
    ``(a, ab, ca)``, ``(ab, b, bc)``, ``(ca, bc, c)`` and child 3 is the central triangle.
    """
    check_level(level, max_level=MAX_LEVEL - 1)
    return num_vertices(level) + _native(level)[2]


def face_centers(level: int) -> np.ndarray:
    """Unit face-centre directions float64 [20 * 4**level, 3] (the same for both labellings)."""
    return get_level(level).centers


def base_face(level: int) -> np.ndarray:
    """Index of the level-0 ancestor of each face, int64 [20 * 4**level]."""
    check_level(level)
    return np.arange(num_faces(level)) // 4**level


def _base_orientation(level: int, num_base_faces: int = 20) -> np.ndarray:
    sign = np.ones(1, dtype=np.int8).repeat(num_base_faces)
    for _ in range(level):
        sign = np.stack([sign, sign, sign, -sign], axis=1).reshape(-1)
    return sign


def orientation(level: int, labelling: str = DEFAULT_LABELLING) -> np.ndarray:
    """Orientation class of each face, int8 [F]: +1 upright, -1 inverted (read-only).

    ``"canonical"`` and ``"native"``: relative to the base face (each central child flips its
    parent's orientation, corner children keep it). ``"north"``: relative to north (+1 apex up, -1
    edge up).
    """
    return get_level(level, labelling).orientation


def subface_order(level: int, tr: int, labelling: str = DEFAULT_LABELLING) -> np.ndarray:
    """Face of level ``level + tr`` at each packed position, int64 [20 * 4**(level + tr)].

    Position ``f * 4**tr + s`` holds sub-face ``s`` of face ``f`` in ``f``'s frame (module
    docstring): for digit ``k < 3`` the corner child at frame vertex ``k``, which is native child
    ``(k + r) % 3`` of a face with shift ``r``, keeping ``r``; for ``k = 3`` the central child, with
    shift ``r + 1`` (the canonical rule; ``"native"`` keeps ``r``, its own rule, so that its order
    is the identity: a plain reshape). Either rule puts sample ``s`` at the same place of every
    face's frame.
    """
    tr = check_level(tr, "tr", max_level=MAX_LEVEL - check_level(level))
    lv = get_level(level, labelling)
    central = (
        0 if lv.labelling == "native" else 1
    )  # shift of the central child: native or canonical rule
    rot = lv.rotation[:, None]  # [F, n]: shift of each sub-face so far
    index = np.arange(num_faces(level))[:, None]  # [F, n]: its native index at the current depth
    for _ in range(tr):
        child = np.concatenate(
            [(np.arange(3) + rot[..., None]) % 3, np.full_like(rot, 3)[..., None]], axis=-1
        )
        index = (4 * index[..., None] + child).reshape(len(index), -1)  # [F, 4n]
        rot = _child_rotations(rot, central).reshape(len(index), -1)
    order = index.reshape(-1)
    order.setflags(write=False)
    return order


def cluster(level: int) -> np.ndarray:
    """Parent (level - 1) of each face of ``level``: ``arange(F) // 4``, int64 [20 * 4**level]."""
    check_level(level, min_level=1)
    return np.arange(num_faces(level)) // 4


def subface_spread(
    level: int, tr: int, labelling: str = DEFAULT_LABELLING, order: np.ndarray | None = None
) -> np.ndarray:
    """How far packed sample ``s`` wanders in the frames of the faces of ``level``, degrees [4**tr].

    For every face, the direction of sample ``s``'s centre from the face centre is measured in the
    face's own slot frame (:func:`frame_up` as y, whatever the orientation class); the result is the
    largest angle between any face's direction and their circular mean. Samples within 0.05 edge
    lengths of the centre (the central child's) have no direction and count as 0. ``order`` defaults
    to :func:`subface_order` (pass ``arange`` to measure the plain index order).
    """
    lv = get_level(level, labelling)
    fine = get_level(level + tr, "native").centers
    order = subface_order(level, tr, labelling) if order is None else order
    offset = fine[order].reshape(len(lv.faces), 4**tr, 3) - lv.centers[:, None, :]
    up = frame_up(lv.vertices, lv.faces)
    right = np.cross(up, lv.centers)
    x, y = np.einsum("fsi,fi->fs", offset, right), np.einsum("fsi,fi->fs", offset, up)
    edge = np.linalg.norm(lv.vertices[lv.faces[:, 1]] - lv.vertices[lv.faces[:, 0]], axis=1)[
        :, None
    ]
    angle = np.arctan2(y, x)
    mean = np.angle(np.exp(1j * angle).sum(axis=0))
    gap = np.abs(np.angle(np.exp(1j * (angle - mean))))
    gap = np.where(np.hypot(x, y) > 0.05 * edge, gap, 0.0)
    return np.degrees(gap.max(axis=0))


def smooth_unpool_stencil(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation from the faces of ``level`` to the centres of their children.

    Child ``4f + j`` takes ``sum_k weight[4f + j, k] * x[index[4f + j, k]]`` over ``f`` and its
    three neighbours: the least-squares plane through their four centres (in the gnomonic tangent
    plane of ``f``), evaluated at the child's centre. Exact for constants (weights sum to 1) and, up
    to the projection, for linear functions.

    Returns:
        index int64 [4F, 4] into level ``level`` and weight float64 [4F, 4].
    """
    check_level(level, max_level=MAX_LEVEL - 1)
    nbr = get_level(level, "native").nbr
    centers = face_centers(level)
    index = np.concatenate([np.arange(len(nbr))[:, None], nbr], axis=1)  # [F, 4]
    c = centers[:, None, :]
    e1 = np.cross(
        centers, np.where(np.abs(centers[:, 2:]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    )
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(centers, e1)

    def plane(points: np.ndarray) -> np.ndarray:  # [F, n, 3] -> design rows [F, n, 3] = (1, u, v)
        g = (
            points / np.einsum("fnd,fnd->fn", points, np.broadcast_to(c, points.shape))[..., None]
            - c
        )
        return np.stack(
            [np.ones(g.shape[:2]), np.einsum("fnd,fd->fn", g, e1), np.einsum("fnd,fd->fn", g, e2)],
            axis=-1,
        )

    design = plane(centers[index])  # [F, 4, 3]
    query = plane(face_centers(level + 1).reshape(-1, 4, 3))  # [F, 4 children, 3]
    pinv = np.linalg.solve(
        np.transpose(design, (0, 2, 1)) @ design, np.transpose(design, (0, 2, 1))
    )
    weight = query @ pinv  # [F, 4 children, 4 stencil faces]
    return np.repeat(index, 4, axis=0), weight.reshape(-1, 4)


def face_areas(level: int) -> np.ndarray:
    """Solid angle (steradians) of each spherical triangle, float64 [F]; they sum to 4 pi."""
    lv = get_level(level)
    a, b, c = (lv.vertices[lv.faces[:, i]] for i in range(3))
    # Van Oosterom & Strackee: tan(E / 2) = |a.(b x c)| / (1 + a.b + b.c + c.a)
    triple = np.einsum("ij,ij->i", a, np.cross(b, c))
    denom = (
        1 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    )
    return 2 * np.arctan2(np.abs(triple), denom)


__all__ = [
    "DEFAULT_LABELLING",
    "LABELLINGS",
    "MAX_LEVEL",
    "UP",
    "Level",
    "base_face",
    "cluster",
    "face_areas",
    "edge_midpoints",
    "face_centers",
    "face_normals",
    "frame_up",
    "get_level",
    "half_edge_twins",
    "local_north",
    "frame_deviation",
    "north_deviation",
    "north_frames",
    "icosphere",
    "neighbours",
    "num_edges",
    "num_faces",
    "num_vertices",
    "orientation",
    "shift_slots",
    "slot_tables",
    "smooth_unpool_stencil",
    "subdivide",
    "subdivision_levels",
    "subface_order",
    "subface_spread",
]
