"""The icosphere as PyG graphs: the triangle dual graph of each level and the subdivision hierarchy.

One node per face. Messages flow from a neighbour to the face (``edge_index[0]`` is the neighbour,
``edge_index[1]`` the face), edges sorted by face then slot, and ``edge_type`` is the slot 0..2 of
the neighbour (the ``RGCNConv`` convention, so PyG's relational layers run on it unchanged).

Both classes are :class:`torch_geometric.data.Data` subclasses whose ``__inc__`` offsets every index
tensor by the node count of its own level, so ``Batch.from_data_list`` and PyG's ``DataLoader``
build disjoint unions (graph after graph) that keep each index inside its own graph.
"""

from __future__ import annotations

import re
import warnings
from functools import lru_cache
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch_geometric.data import Data
from torch_geometric.data.storage import GlobalStorage
from torch_geometric.transforms import BaseTransform
from torch_geometric.utils import scatter

from . import mesh
from ._checks import check_level

NUM_SLOTS = 3
"""Neighbour slots per face: a triangle's three edges."""


def validate_slots(edge_index: Tensor, edge_type: Tensor, num_nodes: int) -> None:
    """Raise unless ``edge_type`` [E] holds slots 0..2 with at most one incoming edge per slot and
    node."""
    if edge_type.dim() != 1 or edge_type.numel() != edge_index.size(1):
        raise ValueError(
            f"edge_type must have shape [E] = [{edge_index.size(1)}], got {list(edge_type.shape)}"
        )
    if edge_type.dtype.is_floating_point or edge_type.dtype == torch.bool:
        raise ValueError(
            f"edge_type must be an integer tensor of slots 0..2, got {edge_type.dtype}"
        )
    if edge_type.numel():
        if int(edge_type.min()) < 0 or int(edge_type.max()) >= NUM_SLOTS:
            raise ValueError("edge_type must hold slots 0, 1 or 2")
        key = edge_index[1] * NUM_SLOTS + edge_type
        if int(torch.bincount(key, minlength=num_nodes * NUM_SLOTS).max()) > 1:
            raise ValueError("each node may have at most one incoming edge per slot (edge_type)")


@lru_cache(maxsize=None)
def _level_tensors(level: int, labelling: str) -> dict[str, Tensor]:
    """Tensors of one icosphere level, built once per process (shared by every graph built from
    them)."""
    return _tensors(mesh.get_level(level, labelling))


def _slot_edges(nbr: Tensor) -> dict[str, Tensor]:
    """``edge_index`` (neighbour -> face, sorted by face then slot) and ``edge_type`` (the slot) of
    ``nbr`` [F, 3]."""
    num = nbr.size(0)
    own = torch.arange(num, device=nbr.device).repeat_interleave(3)
    return {
        "edge_index": torch.stack([nbr.reshape(-1), own]),
        "edge_type": torch.arange(3, device=nbr.device).repeat(num),
    }


def _slots(nbr: Tensor, rev: Tensor) -> dict[str, Tensor]:
    """``edge_index`` / ``edge_type`` of the tables ``nbr`` / ``rev`` [F, 3], and the tables
    themselves when every slot is filled. An empty slot (``nbr == -1``, a boundary edge of an open
    mesh) gets no edge, so the layers' generic path reads zeros there; no full table exists then,
    so the fast path cannot be fed a wrong one."""
    edges = _slot_edges(nbr)
    if not bool((nbr < 0).any()):
        return edges | {"nbr": nbr, "rev": rev}
    filled = edges["edge_index"][0] >= 0
    return {key: value[..., filled] for key, value in edges.items()}


def _tensors(lv: mesh.Level) -> dict[str, Tensor]:
    """The graph tensors of one :class:`sphgnn.mesh.Level` (``nbr`` / ``rev`` only when it is
    closed: :func:`_slots`)."""
    return {
        "pos": torch.from_numpy(lv.centers.astype(np.float32)),
        **_slots(torch.from_numpy(np.array(lv.nbr)), torch.from_numpy(np.array(lv.rev))),
        "orientation": torch.from_numpy((1 - np.asarray(lv.orientation, dtype=np.int64)) // 2),
    }


class MeshGraph(Data):
    """The triangle dual graph of a mesh: one node per face, its three edge-adjacent faces in slots.

    Attributes:
        pos: float [F, 3], face centres.
        edge_index: int64 [2, 3F], neighbour -> face, sorted by face then slot.
        edge_type: int64 [3F], the slot 0..2 (the edge of the face the neighbour lies across).
        nbr: int64 [F, 3], ``nbr[f, k]`` is the face across edge ``k`` of ``f``.
        rev: int64 [F, 3], the slot of ``f`` in ``nbr[f, k]``.
        orientation: int64 [F], the orientation class of each face (0 or 1).
        normal, area, geometry_pos: for a mesh's dual graph (:func:`mesh_dual_graph`), unit face
            normals [F, 3], face areas [F], and the ``pos`` they were computed at.

    Batching offsets ``nbr`` by the node count and leaves ``rev`` and ``orientation`` as they are.
    :meth:`subgraph` keeps ``nbr`` / ``rev`` consistent (remapped) or drops them. A transform that
    moves ``pos`` after the dual graph was built (``NormalizeScale``, ``RandomRotate``, ...)
    leaves ``normal`` and ``area`` behind: :meth:`refresh_geometry` (or the
    :class:`RefreshGeometry` transform) brings them along, and :meth:`validate` refuses them
    stale.
    """

    def check_geometry(self) -> None:
        """Raise if ``normal`` / ``area`` no longer belong to ``pos`` (:meth:`refresh_geometry`)."""
        built = getattr(self, "geometry_pos", None)
        if built is not None and not torch.equal(built, self.pos):
            raise ValueError(
                f"{type(self).__name__}: pos has moved since normal and area were computed (a "
                "transform after MeshDualGraph): call refresh_geometry() or append "
                "RefreshGeometry()"
            )

    def refresh_geometry(self) -> MeshGraph:
        """Bring ``normal`` and ``area`` to where ``pos`` moved, in place; returns ``self``.

        Every geometric transform of PyG is affine, and an affine map moves face centroids as it
        moves the vertices, so the map is recovered from ``geometry_pos -> pos`` (least squares)
        and applied to each face's normal and area (the cofactor matrix). Raises for a move that
        is not affine (e.g. ``RandomJitter``), for one that cannot be told (coplanar centres), and
        for a mirror, which also reverses every face's slot order: mirror the mesh before the dual
        graph instead.
        """
        built = getattr(self, "geometry_pos", None)
        if built is None or torch.equal(built, self.pos):
            return self
        src, dst = built.double(), self.pos.double()
        ones = torch.ones(len(src), 1, dtype=src.dtype, device=src.device)
        design = torch.cat([src, ones], dim=1)
        if len(src) < 4 or int(torch.linalg.matrix_rank(design)) < 4:
            raise ValueError(
                f"{type(self).__name__}.refresh_geometry: the face centres are coplanar, so the "
                "move of pos cannot be told; transform the mesh before MeshDualGraph"
            )
        solution = torch.linalg.lstsq(design, dst).solution  # [4, 3]: rows A (3) and t
        residual = (design @ solution - dst).abs().max()
        if residual > 1e-5 * max(1.0, float(dst.abs().max())):
            raise ValueError(
                f"{type(self).__name__}.refresh_geometry: pos moved by a map that is not affine "
                f"(residual {float(residual):.2g}); normals cannot follow it: recompute the dual "
                "graph from the moved mesh"
            )
        linear = solution[:3].t()  # column form: p' = linear @ p + t
        det = torch.linalg.det(linear)
        if det <= 0:
            raise ValueError(
                f"{type(self).__name__}.refresh_geometry: pos was mirrored, which reverses every "
                "face's winding and slot order; mirror the mesh before MeshDualGraph"
            )
        cofactor = det * torch.linalg.inv(linear).t()
        scaled = self.normal.double() @ cofactor.t()  # each normal times the face's area change
        stretch = scaled.norm(dim=1)
        self.normal = (scaled / stretch[:, None]).to(self.normal.dtype)
        self.area = (self.area.double() * stretch).to(self.area.dtype)
        self.geometry_pos = self.pos.clone()
        return self

    def validate(self, raise_on_error: bool = True) -> bool:
        """PyG's checks, and :meth:`check_geometry`."""
        ok = super().validate(raise_on_error=raise_on_error)
        try:
            self.check_geometry()
        except ValueError:
            if raise_on_error:
                raise
            return False
        return ok

    def __inc__(self, key: str, value: Any, *args: Any, **kwargs: Any) -> Any:
        if key == "nbr":
            return self.num_nodes
        if key == "rev":
            return 0
        return super().__inc__(key, value, *args, **kwargs)

    def subgraph(self, subset: Tensor) -> MeshGraph:
        """PyG's ``Data.subgraph`` (nodes ``subset``: an index or a boolean mask) with the slot
        tables kept true.

        ``edge_index`` / ``edge_type`` are filtered by PyG, so the generic path stays exact. ``nbr``
        is renumbered to the new node order when every neighbour of a kept node is kept (a
        permutation, or whole connected components), with ``rev`` unchanged; otherwise ``nbr`` and
        ``rev`` are dropped, since a face would lose a slot: the fast path then has no table to use.
        """
        out = super().subgraph(subset)
        if getattr(self, "nbr", None) is None:
            return out
        keep = subset.nonzero().view(-1) if subset.dtype == torch.bool else subset
        renumber = torch.full((self.num_nodes,), -1, dtype=torch.long, device=keep.device)
        renumber[keep] = torch.arange(keep.numel(), device=keep.device)
        nbr = renumber[self.nbr[keep]]
        if bool((nbr < 0).any()):
            del out.nbr, out.rev
        else:
            out.nbr, out.rev = nbr, self.rev[keep]
        return out

    def edge_subgraph(self, subset: Tensor) -> MeshGraph:
        """PyG's ``Data.edge_subgraph`` (edges ``subset``). Removing an edge empties a slot, so
        ``nbr`` and ``rev`` are dropped unless every edge is kept: the generic path stays exact,
        and no stale table feeds the fast path."""
        out = super().edge_subgraph(subset)
        kept = int(subset.sum()) if subset.dtype == torch.bool else subset.unique().numel()
        if getattr(out, "nbr", None) is not None and kept < self.edge_index.size(1):
            del out.nbr, out.rev
        return out


DUAL_LABELLINGS = ("native", "north")
"""Slot labellings of a mesh's dual graph: the file's own vertex order, or north frames."""


def _check_dual_labelling(labelling: str) -> None:
    if labelling not in DUAL_LABELLINGS:
        raise ValueError(f"labelling must be one of {DUAL_LABELLINGS}, got {labelling!r}")


def mesh_dual_graph(
    pos: Tensor, face: Tensor, open_boundary: bool = False, labelling: str = "native"
) -> MeshGraph:
    """The dual graph of a manifold, consistently wound triangle mesh: closed, or with
    ``open_boundary`` a mesh with holes or borders (scans, segmentation sets).

    Args:
        pos: float [V, 3] vertex positions.
        face: int64 [3, F] (PyG's ``Data.face``): vertex indices of each triangle. Edge ``k`` of
            face ``f`` runs from vertex ``face[k, f]`` to ``face[(k + 1) % 3, f]``: its slot.
        open_boundary: accept boundary edges (on one face only). Their slots stay empty: no edge
            fills them, so the layers' generic path reads zeros there, as for any graph with
            slots; ``nbr`` / ``rev`` (the fast path's full tables) are then absent.
        labelling: ``"native"`` (default): slot ``k`` is edge ``k`` in the file's vertex order,
            one orientation class; ``"north"``: each face's slots start where its frame points
            closest to the local north (:func:`sphgnn.mesh.north_frames`, up ``-z``), so that the
            slots depend on the geometry, not on which vertex a file lists first, and the faces
            fall into two orientation classes (apex or edge up), as on the sphere.

    Returns:
        A :class:`MeshGraph` with ``pos`` (face centroids), ``edge_index``, ``edge_type``, ``nbr``,
        ``rev`` (closed meshes only), ``orientation`` (all 0 with ``"native"``: a plain mesh has
        one orientation class), ``normal`` (unit face normals, by the winding) and ``area`` [F].

    Raises:
        ValueError: for a mesh that is open (unless ``open_boundary``), non-manifold or not
            consistently wound, naming the offending edge or faces
            (:func:`sphgnn.mesh.half_edge_twins`).
    """
    if pos.dim() != 2 or pos.size(1) != 3 or not pos.is_floating_point():
        raise ValueError(f"pos must be a float tensor [V, 3], got {pos.dtype} {list(pos.shape)}")
    if face.dim() != 2 or face.size(0) != 3:
        raise ValueError(f"face must be [3, F] (PyG's layout), got {list(face.shape)}")
    _check_dual_labelling(labelling)
    faces = face.t().cpu().numpy()
    orientation = np.zeros(len(faces), dtype=np.int64)
    if labelling == "north":
        vertices = pos.detach().cpu().double().numpy()
        shift, classes = mesh.north_frames(vertices, faces, mesh.face_normals(vertices, faces))
        faces = mesh.shift_slots(faces, shift)
        face = torch.from_numpy(np.ascontiguousarray(faces.T)).to(face.device)
        orientation = (1 - classes.astype(np.int64)) // 2
    twin, _, _ = mesh.half_edge_twins(faces, pos.size(0), open_boundary=open_boundary)
    num = faces.shape[0]
    nbr, rev = (torch.from_numpy(t).to(pos.device) for t in mesh.slot_tables(twin))
    tri = pos[face.t()]  # [F, 3 corners, 3]
    cross = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = cross.norm(dim=1, keepdim=True)
    centres = tri.mean(dim=1)
    return MeshGraph(
        pos=centres,
        **_slots(nbr, rev),
        orientation=torch.from_numpy(orientation).to(pos.device),
        normal=cross / norm.clamp_min(torch.finfo(pos.dtype).tiny),
        area=0.5 * norm[:, 0],
        geometry_pos=centres.clone(),
        num_nodes=num,
    )


def vertex_to_face(values: Tensor, face: Tensor) -> Tensor:
    """Per-vertex values ``[V, ...]`` -> per-face ``[F, ...]``: floats by the mean of the three
    corners (exact for values linear in space: the centroid's); integer labels by vote (the label
    of two or three corners; three different ones give the smallest)."""
    if face.dim() != 2 or face.size(0) != 3:
        raise ValueError(f"face must be [3, F] (PyG's layout), got {list(face.shape)}")
    corners = values[face.t()]  # [F, 3, ...]
    if values.is_floating_point():
        return corners.mean(dim=1)
    a, b, c = corners.unbind(1)
    smallest = torch.minimum(torch.minimum(a, b), c)
    return torch.where((a == b) | (a == c), a, torch.where(b == c, b, smallest))


def face_to_vertex(values: Tensor, face: Tensor, area: Tensor, num_vertices: int) -> Tensor:
    """Per-face float values ``[F, ...]`` -> per-vertex ``[V, ...]``: the area-weighted mean over
    the faces around each vertex (a constant stays constant; a vertex in no face gets 0). ``face``
    [3, F] and ``area`` [F] are the mesh's (``MeshGraph.area``)."""
    if not values.is_floating_point():
        raise ValueError(f"values must be floats to average, got {values.dtype}")
    if face.dim() != 2 or face.size(0) != 3 or values.size(0) != face.size(1):
        raise ValueError(
            f"values [F, ...] must have a row per face of face [3, F], got values "
            f"{list(values.shape)} and face {list(face.shape)}"
        )
    if area.shape != (face.size(1),):
        raise ValueError(f"area must be [F] = [{face.size(1)}], got {list(area.shape)}")
    trailing = [1] * (values.dim() - 1)
    weight = area.to(values.dtype)
    index = face.reshape(-1)  # corner 0 of every face, then corner 1, then corner 2
    weighted = (weight.view(-1, *trailing) * values).repeat(3, *trailing)
    total = values.new_zeros(num_vertices, *values.shape[1:]).index_add_(0, index, weighted)
    norm = values.new_zeros(num_vertices).index_add_(0, index, weight.repeat(3))
    return total / norm.clamp_min(torch.finfo(values.dtype).tiny).view(-1, *trailing)


class MeshDualGraph(BaseTransform):
    """A PyG transform: ``Data(pos, face)`` of a triangle mesh -> its :class:`MeshGraph` dual graph
    (``open_boundary``, ``labelling``: as :func:`mesh_dual_graph`).

    The input's other attributes are kept: those with one row per vertex (``x``, ``y`` or any
    ``[V, ...]`` tensor) move to the faces by :func:`vertex_to_face` (floats by the corners' mean,
    integer labels by vote); the rest (graph-level ``y``, names) are copied as they are. The
    mesh's own ``pos`` and ``face`` are replaced by the dual graph's. :func:`face_to_vertex` maps
    per-face outputs back to the vertices (area-weighted). Meshes load with trimesh and
    ``torch_geometric.utils.from_trimesh`` (.obj / .ply / .off / .stl). See
    :func:`mesh_dual_graph` for the attributes and errors.
    """

    def __init__(self, open_boundary: bool = False, labelling: str = "native"):
        _check_dual_labelling(labelling)
        self.open_boundary, self.labelling = open_boundary, labelling

    def forward(self, data: Data) -> MeshGraph:
        """The dual graph of ``data`` (needs ``data.pos`` [V, 3] and ``data.face`` [3, F])."""
        if getattr(data, "pos", None) is None or getattr(data, "face", None) is None:
            raise ValueError("MeshDualGraph needs data.pos [V, 3] and data.face [3, F]")
        dual = mesh_dual_graph(data.pos, data.face, self.open_boundary, self.labelling)
        vertices = data.pos.size(0)
        for key, value in data.items():
            if key in ("pos", "face", "num_nodes") or key in dual:
                continue
            per_vertex = isinstance(value, Tensor) and value.dim() > 0 and value.size(0) == vertices
            dual[key] = vertex_to_face(value, data.face) if per_vertex else value
        return dual


class RefreshGeometry(BaseTransform):
    """A PyG transform: :meth:`MeshGraph.refresh_geometry` (``normal`` and ``area`` follow the
    geometric transforms before it), e.g. ``Compose([MeshDualGraph(), RandomRotate(30),
    RefreshGeometry()])``."""

    def forward(self, data: MeshGraph) -> MeshGraph:
        """``data`` with its ``normal`` / ``area`` brought to its ``pos``."""
        if not isinstance(data, MeshGraph):
            raise ValueError(f"RefreshGeometry needs a MeshGraph, got {type(data).__name__}")
        return data.refresh_geometry()


class SphereGraph(MeshGraph):
    """The dual graph of one icosphere level.

    Attributes:
        pos: float32 [F, 3], unit face-centre directions.
        edge_index: int64 [2, 3F], neighbour -> face, sorted by face then slot.
        edge_type: int64 [3F], the slot 0..2.
        nbr: int64 [F, 3], ``nbr[f, k]`` is the face across edge ``k`` of ``f``.
        rev: int64 [F, 3], the slot of ``f`` in ``nbr[f, k]``.
        orientation: int64 [F], the orientation class of each face, 0 upright, 1 inverted
            (:func:`sphgnn.mesh.orientation`); orientation-aware kernels pick their weights by it.
            Concatenated unchanged by batching.
        level: int, and ``labelling``: str.
    """


def _fresh(tensors: dict[str, Tensor]) -> dict[str, Tensor]:
    """Copies of cached tensors: a graph a user edits in place never changes the cache."""
    return {key: value.clone() for key, value in tensors.items()}


def sphere_graph(level: int, labelling: str = mesh.DEFAULT_LABELLING) -> SphereGraph:
    """The dual graph of icosphere ``level`` (0..9) as a :class:`SphereGraph` with ``20 * 4**level``
    nodes.

    The geometry is built once per process; every call returns its own copies of the tensors.
    """
    level = check_level(level)
    t = _fresh(_level_tensors(level, mesh.check_labelling(labelling)))
    return SphereGraph(**t, num_nodes=len(t["pos"]), level=level, labelling=labelling)


_LEVEL_KEY = re.compile(r"^(face|edge_index|edge_type|nbr|rev|orientation|cluster)_(\d+)$")
_GRAPH_KEYS = ("edge_index", "edge_type", "nbr", "rev", "orientation")


def _centred_volumes(tri: Tensor, graph: Tensor) -> Tensor:
    """The signed volume the triangles ``tri`` [F, 3 corners, 3] of each graph (``graph`` [F],
    0-based) span with their mean centre, float64 [B]: a closed mesh's enclosed volume (wherever
    the centre lies), positive when wound outward."""
    tri = tri.double()
    count = int(graph.max()) + 1
    centre = scatter(tri.mean(1), graph, 0, dim_size=count, reduce="mean")
    volume = torch.linalg.det(tri - centre[graph][:, None]) / 6
    return scatter(volume, graph, 0, dim_size=count, reduce="sum")


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """:func:`_centred_volumes` of one mesh: triangles [F, 3] into ``vertices`` [V, 3]."""
    tri = torch.from_numpy(np.asarray(vertices, dtype=np.float64)[faces])
    return float(_centred_volumes(tri, torch.zeros(len(faces), dtype=torch.long))[0])


def _handedness(vertices: np.ndarray, faces: np.ndarray) -> int:
    """The sign a mirror would flip: of the volume an open mesh spans with its centroid; 0 for a
    flat mesh (a mirror of it is a rotation) and, with a warning, for one whose volume vanishes
    though it is curved (a mirror cannot be told from its geometry)."""
    used = vertices[np.unique(faces)]
    centred = used - used.mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False)
    if spread[-1] <= 1e-6 * spread[0]:
        return 0
    volume = _signed_volume(vertices, faces)
    scale = np.linalg.norm(centred, axis=1).max()  # unchanged by rotations
    if abs(volume) <= 1e-9 * scale**3:
        warnings.warn(
            "MeshHierarchy: this open mesh spans no volume with its centroid, so a mirror of it "
            "(RandomFlip) cannot be told from its geometry and will not be refused",
            stacklevel=3,
        )
        return 0
    return 1 if volume > 0 else -1


class MixedHierarchies(KeyError):
    """A level key one hierarchy of a batch lacks: they differ in depth or boundary. A
    ``KeyError`` (what PyG's storage raises), with its message printed as it is."""

    def __str__(self) -> str:
        return str(self.args[0])


class _LevelStorage(GlobalStorage):
    """A hierarchy's attribute storage: reading a level key it lacks, as PyG's batching reads every
    key of the first sample from each of the others, names the mixed batch."""

    def __getitem__(self, key: str) -> Any:
        try:
            return super().__getitem__(key)
        except KeyError:
            if isinstance(key, str) and _LEVEL_KEY.match(key):
                raise MixedHierarchies(
                    f"a MeshHierarchy holds no {key}: it has levels 0..max_level only, and an "
                    "open one (open_boundary=True) no nbr / rev; a batch must hold hierarchies of "
                    "one depth and one kind (open or closed)"
                ) from None
            raise


class MeshHierarchy(Data):
    """The dual graphs of the subdivision levels ``0 .. max_level`` of a triangle mesh (closed, or
    open with ``open_boundary``) and the cluster maps between them: what
    :class:`sphgnn.nn.MeshPool` / ``MeshUnpool`` pool along.

    One geometry for every level: ``pos`` holds the vertices of the finest level (subdivision only
    appends vertices, so level ``l`` uses the first ones), and each level's face centres, normals
    and areas are computed from it when asked for (:meth:`graph`, :meth:`face_centres`). A
    transform that moves ``pos`` (``NormalizeScale``, ``RandomRotate``, ``RandomScale``, ...)
    therefore moves every level, and nothing derived can go stale. A mirror (``RandomFlip``) turns
    the winding, and with it the slot order, inside out: :meth:`graph` refuses it. A closed mesh is
    wound outward when built (each face's vertex order reversed if it enclosed a negative volume),
    so a mirror shows as a negative volume; an open mesh keeps its winding and the sign of the
    volume it spans with its centroid (``handedness``). A flat mesh has no handedness (a mirror of
    it is a rotation), and neither, said by a warning, has a curved open mesh whose volume vanishes.

    With ``open_boundary`` each boundary edge is an empty slot at every level (subdivision splits
    it in two): no edge fills it, so the layers' generic path reads zeros there, and the levels
    hold no ``nbr`` / ``rev`` (the fast path needs full tables), whether or not the mesh has a
    boundary, so that open and closed samples of one dataset store the same keys.

    Attributes:
        pos: float32 [V, 3], the vertices of the finest level.
        face_l: int64 [3, F_l], the triangles of level ``l`` (into ``pos``), in its slot frames.
        edge_index_l, edge_type_l, nbr_l, rev_l, orientation_l: level ``l``'s dual graph
            (:class:`MeshGraph`; ``nbr_l`` / ``rev_l`` not with ``open_boundary``).
        cluster_l: int64 [F_l] for ``l >= 1``, each face's parent at level ``l - 1``
            (``arange(F_l) // 4``: children of face ``i`` are faces ``4i .. 4i+3``).
        num_levels, labelling, project, open_boundary: ``max_level + 1``, the slot labelling,
            whether face centres lie on the unit sphere, and whether boundaries were accepted.
        handedness: the sign of the volume the mesh spans with its centroid when built (``1`` for
            a closed mesh, ``0`` when it cannot tell a mirror), for the mirror check.

    ``num_nodes`` is the finest level's face count, so per-face features ``x`` / labels ``y`` of
    the finest level batch as PyG node attributes. Batching offsets every level by its own face
    count (faces by the vertex count); a batch of ``B`` hierarchies keeps ``cluster_l ==
    arange(B * F_l) // 4`` and :meth:`level_batch` gives each level's batch vector. A batch of
    hierarchies of different depths, labellings or kinds (open or closed) is refused by name
    (:class:`MixedHierarchies` while batching, or ``ValueError`` when it is used). ``subgraph`` and
    ``edge_subgraph`` are refused: a node subset breaks the cluster maps (take ``graph(l)``'s).

    Args:
        base: the level-0 mesh, ``Data(pos [V, 3], face [3, F])`` (e.g.
            ``torch_geometric.utils.from_trimesh``): manifold, consistently wound, and closed
            unless ``open_boundary``.
        max_level: finest level, 0..9.
        labelling: ``"canonical"``, ``"native"`` or ``"north"`` slot labelling and orientation
            classes as on the sphere (:func:`sphgnn.mesh.subdivision_levels`; default
            :data:`~sphgnn.mesh.DEFAULT_LABELLING`).
        project: push new vertices to the unit sphere (for a base mesh inscribed in it).
        open_boundary: accept a mesh with holes or borders (boundary edges on one face only).
    """

    def __init__(
        self,
        base: Data | None = None,
        max_level: int | None = None,
        labelling: str = mesh.DEFAULT_LABELLING,
        project: bool = False,
        open_boundary: bool = False,
        **kwargs: Any,
    ):
        if base is None:  # PyG rebuilds instances (batching, slicing) from keyword tensors
            self._data_init(**kwargs)
            return
        if getattr(base, "pos", None) is None or getattr(base, "face", None) is None:
            raise ValueError("base must be a Data with pos [V, 3] and face [3, F]")
        vertices = base.pos.detach().cpu().double().numpy()
        faces = base.face.t().cpu().numpy()
        if not open_boundary and _signed_volume(vertices, faces) < 0:
            faces = faces[:, ::-1]  # wound inward: outward, as every closed mesh here
        levels = mesh.subdivision_levels(
            vertices, faces, check_level(max_level, "max_level"), labelling, project, open_boundary
        )
        graphs = [_tensors(lv) for lv in levels]
        if open_boundary:  # the same keys whether or not this mesh has a boundary
            graphs = [{k: v for k, v in g.items() if k not in ("nbr", "rev")} for g in graphs]
        self._init_levels(levels, graphs, mesh.check_labelling(labelling), project, kwargs)
        self.open_boundary = bool(open_boundary)
        if open_boundary:
            self.handedness = _handedness(vertices, faces)

    def _data_init(self, **kwargs: Any) -> None:
        """``Data.__init__`` with the hierarchy's storage (:class:`_LevelStorage`)."""
        Data.__init__(self, **kwargs)
        object.__setattr__(self._store, "__class__", _LevelStorage)  # storages keep attributes

    def _init_levels(
        self,
        levels: list[mesh.Level],
        graphs: list[dict[str, Tensor]],
        labelling: str,
        project: bool,
        kwargs: dict,
    ) -> None:
        attrs: dict[str, Any] = {}
        for level, (lv, t) in enumerate(zip(levels, graphs)):
            attrs[f"face_{level}"] = torch.from_numpy(np.ascontiguousarray(lv.faces.T))
            attrs.update({f"{key}_{level}": t[key] for key in _GRAPH_KEYS if key in t})
            if level:
                attrs[f"cluster_{level}"] = torch.arange(len(lv.faces)) // 4
        self._data_init(
            pos=torch.from_numpy(levels[-1].vertices.astype(np.float32)),
            num_nodes=len(levels[-1].faces),
            num_levels=len(levels),
            labelling=labelling,
            project=bool(project),
            open_boundary=False,
            handedness=1,
            **attrs,
            **kwargs,
        )

    def __inc__(self, key: str, value: Any, *args: Any, **kwargs: Any) -> Any:
        match = _LEVEL_KEY.match(key)
        if match:  # offsets by the graph's own count at that level, read from the tensors
            name = match.group(1)
            if name == "face":
                return self.pos.size(0)
            if name == "edge_index":  # the level's face count (open meshes lack slots)
                return self[f"face_{match.group(2)}"].size(1)
            if name == "nbr":
                return value.size(0)
            if name == "cluster":
                return value.size(0) // 4
            return 0
        return super().__inc__(key, value, *args, **kwargs)

    def __cat_dim__(self, key: str, value: Any, *args: Any, **kwargs: Any) -> Any:
        if key.startswith("face_") and _LEVEL_KEY.match(key):
            return -1
        return super().__cat_dim__(key, value, *args, **kwargs)

    def _one(self, key: str, what: str) -> Any:
        """Graph-level ``key``, which a batch stores once per graph: refused unless they agree."""
        value = self[key]
        values = value.tolist() if isinstance(value, Tensor) else value
        if not isinstance(values, list):
            return values
        if len(set(values)) > 1:
            raise ValueError(
                f"this batch mixes {type(self).__name__} samples of different {what} "
                f"({sorted(set(values))}): batch hierarchies of one depth and labelling"
            )
        return values[0]

    def _check_one_kind(self) -> None:
        """Refuse, by name, a batch of hierarchies of different labellings or kinds (open or
        closed)."""
        self._one("labelling", "labellings")
        if "open_boundary" in self:
            self._one("open_boundary", "kinds (open_boundary)")

    @property
    def max_level(self) -> int:
        """Finest level held (a batch of mixed depths is refused here, by name)."""
        if "num_levels" not in self:
            raise AttributeError(f"this {type(self).__name__} holds no levels")
        return int(self._one("num_levels", "max_level (num_levels)")) - 1

    @property
    def labelling_name(self) -> str:
        """The slot labelling (a batch stores one copy per graph: refused unless they agree)."""
        return self._one("labelling", "labellings")

    def face_centres(self, level: int) -> Tensor:
        """Face centres [F_l, 3] of ``level`` from ``pos`` (on the unit sphere with ``project``),
        in ``pos``'s dtype."""
        check_level(level, "level", max_level=self.max_level)
        tri = self.pos.double()[self[f"face_{level}"].t()]
        centres = tri.mean(dim=1)
        if bool(self._one("project", "project flags")):
            centres = centres / centres.norm(dim=1, keepdim=True)
        return centres.to(self.pos.dtype)

    def _volumes(self) -> Tensor:
        """:func:`_centred_volumes` of each graph's level-0 faces, float64 [B]."""
        return _centred_volumes(self.pos[self["face_0"].t()], self.level_batch(0))

    def _check_winding(self) -> None:
        """Raise if ``pos`` was mirrored: a mirror turns the winding and the slot order inside
        out, so each graph's volume (:meth:`_volumes`) turns against its ``handedness``."""
        volume = self._volumes()
        expected = torch.as_tensor(getattr(self, "handedness", 1), device=volume.device).view(-1)
        if bool(((expected != 0) & (torch.sign(volume) == -expected)).any()):
            raise ValueError(
                f"{type(self).__name__}: pos was mirrored (e.g. by RandomFlip): its faces now wind "
                "the other way and so do their slots; mirror the mesh before building the "
                "hierarchy"
            )

    def graph(self, level: int) -> MeshGraph:
        """Level ``level`` as a :class:`MeshGraph` with its face centres (for a batch: the
        disjoint union of its copies)."""
        return MeshGraph(**self._level_attrs(level))

    def _level_attrs(self, level: int) -> dict[str, Any]:
        check_level(level, "level", max_level=self.max_level)
        self._check_one_kind()  # a mixed batch is refused before a level is read
        self._check_winding()
        attrs = {key: self[f"{key}_{level}"] for key in _GRAPH_KEYS if f"{key}_{level}" in self}
        return attrs | {
            "pos": self.face_centres(level),
            "num_nodes": self[f"face_{level}"].size(1),
        }

    def level_batch(self, level: int) -> Tensor:
        """The graph of each face of ``level`` [F_l] (zeros for one hierarchy): children of face
        ``i`` are faces ``4i .. 4i+3`` across a whole batch too."""
        check_level(level, "level", max_level=self.max_level)
        batch = getattr(self, "batch", None)
        if batch is None:
            faces = self[f"face_{level}"]
            return torch.zeros(faces.size(1), dtype=torch.long, device=faces.device)
        return batch[:: 4 ** (self.max_level - level)]

    def cluster(self, level: int) -> Tensor:
        """Parent index (level ``level - 1``) of each face of ``level``."""
        check_level(level, "level", max_level=self.max_level, min_level=1)
        return self[f"cluster_{level}"]

    def subgraph(self, subset: Tensor) -> MeshHierarchy:
        """Refused: a node subset of the finest level breaks the cluster maps between levels."""
        raise ValueError(
            f"{type(self).__name__}.subgraph: a subset of faces breaks the cluster maps between "
            "levels (children of face i are 4i..4i+3); take graph(level).subgraph(subset)"
        )

    def edge_subgraph(self, subset: Tensor) -> MeshHierarchy:
        """Refused, as :meth:`subgraph`."""
        raise ValueError(
            f"{type(self).__name__}.edge_subgraph: the levels' slots are tied to their faces; "
            "take graph(level).edge_subgraph(subset)"
        )

    def validate(self, raise_on_error: bool = True) -> bool:
        """PyG's checks, and each level's: face / slot / cluster tables of the right shapes and
        in range, slots 0..2 filled once each, every edge inside one graph of a batch, one depth,
        labelling and kind, and not mirrored."""
        ok = super().validate(raise_on_error=raise_on_error)
        try:
            max_level = self.max_level
            self._check_one_kind()
            self._check_winding()
            vertices = self.pos.size(0)
            for level in range(max_level + 1):
                faces = self[f"face_{level}"]
                n = faces.size(-1)
                if faces.shape != (3, n) or int(faces.min()) < 0 or int(faces.max()) >= vertices:
                    raise ValueError(f"face_{level} must be [3, F] indices into pos")
                edges, slots = self[f"edge_index_{level}"], self[f"edge_type_{level}"]
                if (
                    edges.dim() != 2
                    or edges.size(0) != 2
                    or (edges.numel() and (int(edges.min()) < 0 or int(edges.max()) >= n))
                ):
                    raise ValueError(f"edge_index_{level} must be [2, E] face indices of its level")
                validate_slots(edges, slots, n)  # edge_type_l: [E], slots 0..2, one edge each
                graph = self.level_batch(level)
                if not torch.equal(graph[edges[0]], graph[edges[1]]):
                    raise ValueError(f"edge_index_{level} joins faces of different graphs")
                nbr = self[f"nbr_{level}"] if f"nbr_{level}" in self else None
                if nbr is not None and (
                    nbr.shape != (n, 3) or int(nbr.min()) < 0 or int(nbr.max()) >= n
                ):
                    raise ValueError(f"nbr_{level} must be [{n}, 3] face indices of its level")
                if level and not torch.equal(
                    self[f"cluster_{level}"], torch.arange(n, device=faces.device) // 4
                ):
                    raise ValueError(f"cluster_{level} must be arange({n}) // 4")
        except (ValueError, KeyError):  # KeyError: a level key missing (MixedHierarchies)
            if raise_on_error:
                raise
            return False
        return ok


class SphereHierarchy(MeshHierarchy):
    """The :class:`MeshHierarchy` of the icosahedron projected to the sphere: icosphere levels
    ``0 .. max_level``, whose levels are the graphs of :func:`sphere_graph`.

    Built from cached per-level tensors (built once per process, level 8 in about 3 s); another
    hierarchy costs only copies of them (its own: editing it in place changes no other).

    Args:
        max_level: finest level, 0..9.
        labelling: ``"canonical"``, ``"native"`` or ``"north"`` slot labelling (see
            :mod:`sphgnn.mesh`; default :data:`~sphgnn.mesh.DEFAULT_LABELLING`).
    """

    def __init__(
        self, max_level: int | None = None, labelling: str = mesh.DEFAULT_LABELLING, **kwargs: Any
    ):
        if max_level is None:
            self._data_init(**kwargs)
            return
        max_level = check_level(max_level, "max_level")
        labelling = mesh.check_labelling(labelling)
        levels = [mesh.get_level(level, labelling) for level in range(max_level + 1)]
        graphs = [_fresh(_level_tensors(level, labelling)) for level in range(max_level + 1)]
        self._init_levels(levels, graphs, labelling, True, kwargs)

    def graph(self, level: int) -> SphereGraph:
        """Level ``level`` as a :class:`SphereGraph` (for a batch: the disjoint union of its
        copies)."""
        return SphereGraph(**self._level_attrs(level), level=level, labelling=self.labelling_name)


__all__ = [
    "DUAL_LABELLINGS",
    "NUM_SLOTS",
    "MeshDualGraph",
    "MeshGraph",
    "MeshHierarchy",
    "MixedHierarchies",
    "RefreshGeometry",
    "SphereGraph",
    "SphereHierarchy",
    "face_to_vertex",
    "mesh_dual_graph",
    "sphere_graph",
    "validate_slots",
    "vertex_to_face",
]
