"""The dual graph of any closed triangle mesh (MeshDualGraph) and the half-edge pairing under it."""

import warnings

import numpy as np
import pytest
import torch
import trimesh
from torch_geometric.data import Batch, Data
from torch_geometric.utils import from_trimesh

from sphgnn import mesh
from sphgnn.graph import (
    MeshDualGraph,
    MeshGraph,
    MeshHierarchy,
    SphereHierarchy,
    mesh_dual_graph,
    sphere_graph,
)
from sphgnn.nn import MeshConv, MeshPool, OrientedMeshConv


def shapes():
    return {
        "torus": trimesh.creation.torus(major_radius=1.0, minor_radius=0.3),
        "box": trimesh.creation.box(extents=(1.0, 2.0, 3.0)).subdivide(),
        "capsule": trimesh.creation.capsule(height=1.0, radius=0.4),
    }


@pytest.mark.parametrize("name", ["torus", "box", "capsule"])
def test_dual_graph_matches_trimesh_adjacency_and_geometry(name):
    m = shapes()[name]
    g = MeshDualGraph()(from_trimesh(m))
    F = len(m.faces)
    assert isinstance(g, MeshGraph) and g.num_nodes == F and g.edge_index.shape == (2, 3 * F)
    pairs = {tuple(sorted(p)) for p in m.face_adjacency.tolist()}
    ours = {tuple(sorted((f, int(n)))) for f, row in enumerate(g.nbr.tolist()) for n in row}
    assert ours == pairs
    # slot k is the face across edge (v_k, v_k+1), and rev points back across the same edge
    faces = m.faces
    f = np.arange(F)[:, None]
    nbr, rev = g.nbr.numpy(), g.rev.numpy()
    np.testing.assert_array_equal(nbr[nbr, rev], np.broadcast_to(f, nbr.shape))
    for k in range(3):
        np.testing.assert_array_equal(faces[f[:, 0], k], faces[nbr[:, k], (rev[:, k] + 1) % 3])
    np.testing.assert_allclose(g.pos.numpy(), m.triangles_center, atol=1e-6)
    np.testing.assert_allclose(g.area.numpy(), m.area_faces, rtol=1e-5)
    np.testing.assert_allclose(g.normal.numpy(), m.face_normals, atol=1e-5)
    assert torch.equal(g.orientation, torch.zeros(F, dtype=torch.long))


def test_dual_graph_of_the_icosphere_is_sphere_graph():
    for labelling in mesh.LABELLINGS:
        v, f = mesh.icosphere(3, labelling)
        g = mesh_dual_graph(torch.from_numpy(v.copy()), torch.from_numpy(f.T.copy()))
        ref = sphere_graph(3, labelling)
        for key in ("edge_index", "edge_type", "nbr", "rev"):
            assert torch.equal(g[key], ref[key]), key
        assert (torch.einsum("fi,fi->f", g.normal, g.pos) > 0).all()  # outward winding


def test_layers_run_on_a_batch_of_dual_graphs_both_paths_agree():
    graphs = [MeshDualGraph()(from_trimesh(m)) for m in shapes().values()]
    batch = Batch.from_data_list(graphs)
    x = torch.randn(batch.num_nodes, 5)
    for conv in (MeshConv(5, 4), OrientedMeshConv(5, 4)):
        with warnings.catch_warnings():  # plain meshes: one orientation class (warned, tested)
            warnings.simplefilter("ignore", UserWarning)
            generic = conv(x, batch.edge_index, batch.edge_type, orientation=batch.orientation)
        torch.testing.assert_close(
            conv(x, nbr=batch.nbr, orientation=batch.orientation), generic, rtol=1e-5, atol=1e-6
        )
        offset = 0
        for g in graphs:  # the batch is the disjoint union
            one = conv(x[offset : offset + g.num_nodes], nbr=g.nbr, orientation=g.orientation)
            torch.testing.assert_close(
                generic[offset : offset + g.num_nodes], one, rtol=1e-5, atol=1e-6
            )
            offset += g.num_nodes


def test_bad_meshes_are_named():
    box = trimesh.creation.box()
    faces = box.faces
    cases = {
        "open mesh: the edge lies on one face only": faces[:-1],
        "non-manifold: the edge lies on 3 faces": np.concatenate([faces, faces[:1]]),
        "not consistently wound": np.concatenate([faces[:-1], faces[-1:, ::-1]]),
        "repeats a vertex": np.concatenate([faces, [[0, 0, 1]]]),
    }
    pos = torch.from_numpy(box.vertices).float()
    for message, bad in cases.items():
        with pytest.raises(ValueError, match=message):
            mesh_dual_graph(pos, torch.from_numpy(np.ascontiguousarray(bad.T)))
    with pytest.raises(
        ValueError, match=r"edge \(\d+, \d+\) of face\(s\) \[\d+\]"
    ):  # names the edge and face
        mesh.half_edge_twins(faces[:-1])
    with pytest.raises(ValueError, match=r"face must be \[3, F\]"):
        mesh_dual_graph(pos, torch.from_numpy(faces))
    with pytest.raises(ValueError, match=r"pos must be a float tensor \[V, 3\]"):
        mesh_dual_graph(pos.long(), torch.from_numpy(faces.T.copy()))
    with pytest.raises(ValueError, match="needs data.pos"):
        MeshDualGraph()(Data(pos=pos))


# -------------------------------------------------------------------------- hierarchies of any mesh


def test_mesh_hierarchy_subdivides_any_closed_mesh_with_the_sphere_layout():
    box = from_trimesh(trimesh.creation.box())
    h = MeshHierarchy(box, 3, labelling="canonical")
    assert h.max_level == 3 and h.num_nodes == 12 * 4**3
    for level in range(4):
        g = h.graph(level)
        assert isinstance(g, MeshGraph) and g.num_nodes == 12 * 4**level
        # each level is the dual graph of its own mesh,
        # and its classes are (4^l + 2^l) / 2 upright per base face
        assert int((g.orientation == 0).sum()) == 12 * (4**level + 2**level) // 2
    levels = mesh.subdivision_levels(box.pos.double().numpy(), box.face.t().numpy(), 3, "native")
    native = MeshHierarchy(box, 2, labelling="native")
    for lv in levels[:3]:
        ref = mesh_dual_graph(
            torch.from_numpy(lv.vertices.copy()), torch.from_numpy(lv.faces.T.copy())
        )
        assert torch.equal(native[f"nbr_{lv.level}"], ref.nbr) and torch.equal(
            native[f"rev_{lv.level}"], ref.rev
        )
    # children of face i are 4i..4i+3 and tile it:
    # corner child j keeps the parent's (native) vertex j
    for j in range(3):
        np.testing.assert_array_equal(levels[2].faces[j::4][:, j], levels[1].faces[:, j])
    np.testing.assert_allclose(
        levels[2].centers.reshape(-1, 4, 3).mean(axis=1), levels[1].centers, atol=1e-12
    )
    assert torch.equal(h.cluster(3), torch.arange(12 * 64) // 4)


def test_the_sphere_hierarchy_is_the_icosahedron_special_case():
    v, f = mesh.icosphere(0, "native")
    base = Data(pos=torch.from_numpy(v.copy()), face=torch.from_numpy(f.T.copy()))
    for labelling in mesh.LABELLINGS:
        general, sphere = (
            MeshHierarchy(base, 3, labelling, project=True),
            SphereHierarchy(3, labelling),
        )
        assert set(general.keys()) == set(sphere.keys()) and general.num_nodes == sphere.num_nodes
        for key in sphere.keys():
            if isinstance(sphere[key], torch.Tensor):
                assert torch.allclose(general[key].to(sphere[key].dtype), sphere[key]), (
                    labelling,
                    key,
                )


def test_batches_of_different_meshes_keep_every_level_inside_its_graph():
    meshes = [from_trimesh(trimesh.creation.box()), from_trimesh(trimesh.creation.icosahedron())]
    hs = [MeshHierarchy(m, 2, labelling="north") for m in meshes]
    batch = Batch.from_data_list(hs)
    conv, pool = OrientedMeshConv(3, 2), MeshPool("max")
    for level in range(3):
        g = batch.graph(level)
        x = torch.randn(g.num_nodes, 3)
        out = conv(x, g.edge_index, g.edge_type, orientation=g.orientation)
        torch.testing.assert_close(
            conv(x, nbr=g.nbr, orientation=g.orientation), out, rtol=1e-5, atol=1e-6
        )
        parts, offset = [], 0
        for h in hs:
            one = h.graph(level)
            parts.append(
                conv(x[offset : offset + one.num_nodes], nbr=one.nbr, orientation=one.orientation)
            )
            offset += one.num_nodes
        torch.testing.assert_close(out, torch.cat(parts), rtol=1e-5, atol=1e-6)
        if level:
            pooled = pool(x, batch.cluster(level), batch.graph(level - 1).num_nodes)
            torch.testing.assert_close(pooled, pool(x))  # children are contiguous in the batch too


def _box_hierarchy(max_level=2, labelling="north"):
    return MeshHierarchy(
        from_trimesh(trimesh.creation.box(extents=(1, 2, 3))), max_level, labelling
    )


def _parents_are_their_childrens_mean(h):
    """A flat 1-to-4 split keeps each face's centroid the mean of its children's."""
    for level in range(1, h.max_level + 1):
        fine, coarse = h.graph(level).pos, h.graph(level - 1).pos
        torch.testing.assert_close(fine.view(-1, 4, 3).mean(1), coarse, rtol=0, atol=1e-5)


def test_pyg_geometric_transforms_move_every_level_of_a_hierarchy():
    import torch_geometric.transforms as T

    h = _box_hierarchy()
    before = [h.graph(level) for level in range(3)]
    torch.manual_seed(0)
    for transform in (T.NormalizeScale(), T.RandomRotate(180, axis=0), T.RandomScale((2, 3))):
        h = transform(h)
        _parents_are_their_childrens_mean(h)  # a transform of one level alone breaks this
        for level in range(3):
            g = h.graph(level)
            assert torch.equal(g.nbr, before[level].nbr)
            # every level's centres are the moved vertices' centroids
            tri = h.pos.double()[h[f"face_{level}"].t()]
            torch.testing.assert_close(g.pos, tri.mean(1).float())
    for level in range(3):  # NormalizeScale, a rotation, a scaling: centres moved as a whole
        d0 = torch.cdist(before[level].pos, before[level].pos)
        d1 = torch.cdist(h.graph(level).pos, h.graph(level).pos)
        ratio = d1[d0 > 0] / d0[d0 > 0]
        torch.testing.assert_close(
            ratio, torch.full_like(ratio, float(ratio.mean())), atol=1e-4, rtol=0
        )
    h2 = T.ToUndirected()(h)  # nothing for it to merge: the levels carry no plain edge_index
    assert torch.equal(h2.graph(2).edge_index, before[2].edge_index)


def test_a_mirrored_hierarchy_and_node_subsets_are_refused_in_one_line():
    import torch_geometric.transforms as T

    h = _box_hierarchy()
    with pytest.raises(ValueError, match="mirrored"):
        T.RandomFlip(axis=0, p=1.0)(h).graph(1)
    inward = from_trimesh(trimesh.creation.box())
    inward.face = inward.face.flip(0)  # a closed mesh wound inward: wound outward when built
    turned = MeshHierarchy(inward, 1, "native")
    assert torch.equal(turned.face_0, inward.face.flip(0))  # each face's order reversed back
    assert int(turned.handedness) == 1 and turned.graph(1).num_nodes == 48
    with pytest.raises(ValueError, match="mirrored"):
        T.RandomFlip(axis=0, p=1.0)(turned).graph(1)
    with pytest.raises(ValueError, match="breaks the cluster maps"):
        h.subgraph(torch.randperm(h.num_nodes))
    with pytest.raises(ValueError, match="take graph"):
        h.edge_subgraph(torch.ones(10, dtype=torch.bool))


def test_batches_of_mixed_depth_or_labelling_are_refused_by_name():
    mixed_depth = Batch.from_data_list([_box_hierarchy(1), _box_hierarchy(2)])
    with pytest.raises(ValueError, match=r"different max_level.*\[2, 3\]"):
        mixed_depth.graph(0)
    from sphgnn.graph import MixedHierarchies

    with pytest.raises(MixedHierarchies, match="holds no face_2: it has levels 0..max_level"):
        Batch.from_data_list([_box_hierarchy(2), _box_hierarchy(1)])  # the deeper one first
    scan = MeshHierarchy(_open_box(), 1, open_boundary=True)
    with pytest.raises(MixedHierarchies, match="holds no nbr_0.*one kind"):
        Batch.from_data_list([_box_hierarchy(1), scan])
    open_first = Batch.from_data_list([scan, _box_hierarchy(1)])  # collates: the first's keys
    with pytest.raises(ValueError, match=r"different kinds \(open_boundary\)"):
        open_first.graph(0)
    assert not open_first.validate(raise_on_error=False)
    closed_scan = MeshHierarchy(from_trimesh(trimesh.creation.box()), 1, open_boundary=True)
    assert "nbr_0" not in closed_scan  # the keys follow the flag, not the mesh
    Batch.from_data_list([scan, closed_scan]).graph(1)
    mixed = Batch.from_data_list([_box_hierarchy(2, "north"), _box_hierarchy(2, "canonical")])
    with pytest.raises(ValueError, match="different labellings"):
        mixed.graph(0)
    one = Batch.from_data_list([_box_hierarchy(2), _box_hierarchy(2)])
    one.validate()
    assert torch.equal(one.level_batch(0), torch.arange(2).repeat_interleave(12))
    assert torch.equal(one.level_batch(2), one.batch)
    one.nbr_1[0, 0] = 10**6
    with pytest.raises(ValueError, match="nbr_1 must be"):
        one.validate()
    crossing = Batch.from_data_list([_box_hierarchy(2), _box_hierarchy(2)])
    crossing.edge_index_1[0, 0] = 60  # a face of the second box feeds one of the first
    with pytest.raises(ValueError, match="edge_index_1 joins faces of different graphs"):
        crossing.validate()
    crossing = Batch.from_data_list([_box_hierarchy(2), _box_hierarchy(2)])
    crossing.edge_index_2[0, 0] = 10**6
    with pytest.raises(ValueError, match="edge_index_2 must be"):
        crossing.validate()
    crossing = Batch.from_data_list([_box_hierarchy(2), _box_hierarchy(2)])
    crossing.edge_type_0[0] = crossing.edge_type_0[1]  # two edges into one slot
    with pytest.raises(ValueError, match="at most one incoming edge per slot"):
        crossing.validate()


def _open_box(removed: int = 1) -> Data:
    """A box of 48 triangles with its first ``removed`` cut out: a hole, not flat."""
    m = trimesh.creation.box(extents=(1.0, 2.0, 3.0)).subdivide()
    return Data(
        pos=torch.from_numpy(m.vertices).float(),
        face=torch.from_numpy(m.faces[removed:].T.copy()),
    )


@pytest.mark.filterwarnings("ignore:OrientedMeshConv sees one orientation class")  # level 0
@pytest.mark.parametrize("labelling", ["native", "north", "canonical"])
def test_an_open_hierarchy_keeps_its_boundary_as_empty_slots_at_every_level(labelling):
    from sphgnn.testing import reference_conv

    base = _open_box()
    h = MeshHierarchy(base, 2, labelling, open_boundary=True)
    h.validate()
    f0 = base.face.size(1)
    boundary = 3 * f0 - mesh_dual_graph(base.pos, base.face, open_boundary=True).num_edges
    assert boundary == 3  # one triangle cut out
    vertices, faces = base.pos.double().numpy(), base.face.t().numpy()
    for lv in mesh.subdivision_levels(vertices, faces, 2, labelling, open_boundary=True):
        empty = lv.nbr < 0
        assert torch.equal(torch.from_numpy(empty), torch.from_numpy(lv.rev < 0)) and empty.any()
        f, k = np.nonzero(~empty)  # every filled slot points back across the same edge
        np.testing.assert_array_equal(lv.nbr[lv.nbr[f, k], lv.rev[f, k]], f)
    for level in range(3):
        g = h.graph(level)
        faces = f0 * 4**level
        assert g.num_nodes == faces and "nbr" not in g and "rev" not in g
        # subdivision splits each boundary edge in two: 2**l empty slots per edge of level 0
        assert g.edge_index.size(1) == 3 * faces - boundary * 2**level
        # the level is the dual graph of its own triangles, which are in its slot frames
        own = mesh_dual_graph(h.pos, h[f"face_{level}"], open_boundary=True)
        assert torch.equal(g.edge_index, own.edge_index)
        assert torch.equal(g.edge_type, own.edge_type)
        if level:  # a face on the boundary is the child of a face on the boundary
            short = torch.bincount(g.edge_index[1], minlength=faces) < 3
            coarse = h.graph(level - 1)
            coarse_short = torch.bincount(coarse.edge_index[1], minlength=faces // 4) < 3
            assert short.any() and bool(coarse_short[h.cluster(level)[short]].all())
        conv = OrientedMeshConv(3, 4).double()
        x = torch.randn(faces, 3, dtype=torch.float64)
        torch.testing.assert_close(
            conv(x, g.edge_index, g.edge_type, orientation=g.orientation),
            reference_conv(conv, x, g.edge_index, g.edge_type, g.orientation),  # zeros there
            rtol=0,
            atol=1e-12,
        )


def test_batches_of_open_hierarchies_offset_each_level_by_its_face_count():
    a = MeshHierarchy(_open_box(1), 2, open_boundary=True)  # 3 empty slots
    b = MeshHierarchy(_open_box(4), 2, open_boundary=True)  # more
    batch = Batch.from_data_list([a, b])
    batch.validate()
    for level in range(3):
        ga, gb, both = a.graph(level), b.graph(level), batch.graph(level)
        assert torch.equal(
            both.edge_index, torch.cat([ga.edge_index, gb.edge_index + ga.num_nodes], dim=1)
        )
        counts = batch.level_batch(level).bincount()
        assert counts.tolist() == [ga.num_nodes, gb.num_nodes]


def test_the_mirror_check_is_per_graph_in_a_batch():
    a = MeshHierarchy(_open_box(), 1, open_boundary=True)
    b = MeshHierarchy(_open_box(), 1, open_boundary=True)
    b.pos = b.pos + torch.tensor([10.0, 0.0, 0.0])  # elsewhere: each graph has its own centre
    batch = Batch.from_data_list([a, b])
    batch.graph(1)
    second = batch.batch.new_zeros(batch.pos.size(0), dtype=torch.bool)
    second[a.pos.size(0) :] = True
    batch.pos[second, 1] *= -1  # mirror the second mesh only: the volumes would sum to 0
    with pytest.raises(ValueError, match="pos was mirrored"):
        batch.graph(1)


def test_an_open_hierarchy_refuses_a_mirror_unless_it_is_flat():
    import torch_geometric.transforms as T

    h = MeshHierarchy(_open_box(), 1, "north", open_boundary=True)
    torch.manual_seed(0)
    moved = T.RandomRotate(90, axis=1)(T.NormalizeScale()(h.clone()))
    moved.graph(1)  # a rotation and a scaling keep the handedness
    with pytest.raises(ValueError, match="pos was mirrored"):
        T.RandomFlip(axis=0, p=1.0)(h.clone()).graph(1)
    square = torch.tensor([[2.0, 3, 4], [3, 3, 4], [3, 4, 4], [2, 4, 4]])
    flat = Data(pos=square, face=torch.tensor([[0, 1, 2], [0, 2, 3]]).t())  # two triangles
    f = MeshHierarchy(flat, 1, open_boundary=True)
    assert int(f.handedness) == 0  # a mirror of a flat mesh is a rotation: nothing to refuse
    T.RandomFlip(axis=0, p=1.0)(f).graph(1)
    sheet = torch.cartesian_prod(torch.arange(6.0), torch.arange(6.0))
    bumpy = torch.cat([sheet, 1e-3 * (sheet**2).sum(1, keepdim=True)], dim=1)  # nearly flat
    cells = [(6 * i + j, 6 * i + j + 6, 6 * i + j + 1) for i in range(5) for j in range(5)]
    cells += [(6 * i + j + 1, 6 * i + j + 6, 6 * i + j + 7) for i in range(5) for j in range(5)]
    nearly = MeshHierarchy(Data(pos=bumpy, face=torch.tensor(cells).t()), 1, open_boundary=True)
    assert int(nearly.handedness) != 0
    T.RandomRotate(45, axis=2)(T.RandomRotate(60, axis=0)(nearly)).graph(1)  # not a mirror
    box = _open_box()
    twins = Data(
        pos=torch.cat([box.pos, -box.pos]), face=torch.cat([box.face, box.face + len(box.pos)], 1)
    )
    with pytest.warns(UserWarning, match="cannot be told from its geometry"):
        balanced = MeshHierarchy(twins, 0, open_boundary=True)  # a box and its point reflection
    assert int(balanced.handedness) == 0


def test_mesh_hierarchy_refuses_open_meshes():
    box = trimesh.creation.box()
    open_box = Data(
        pos=torch.from_numpy(box.vertices).float(), face=torch.from_numpy(box.faces[:-1].T.copy())
    )
    with pytest.raises(ValueError, match="open mesh"):
        MeshHierarchy(open_box, 2)
    with pytest.raises(ValueError, match="base must be a Data with pos"):
        MeshHierarchy(Data(x=torch.zeros(3)), 2)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 1e-6)])
def test_layers_equal_the_formula_on_a_non_sphere_hierarchy_both_paths(dtype, tol, naive_mesh_conv):
    h = MeshHierarchy(from_trimesh(trimesh.creation.box()), 2, labelling="north")
    g = h.graph(2)  # 192 faces of a subdivided box, two orientation classes
    assert set(g.orientation.tolist()) == {0, 1}
    for conv in (MeshConv(3, 2).to(dtype), OrientedMeshConv(3, 2).to(dtype)):
        x = torch.randn(g.num_nodes, 3, dtype=dtype)
        orientation = g.orientation if conv.num_orientations > 1 else None
        ref = naive_mesh_conv(conv, x, g.edge_index, g.edge_type, orientation)
        generic = conv(x, g.edge_index, g.edge_type, orientation=g.orientation)
        fast = conv(x, nbr=g.nbr, orientation=g.orientation)
        torch.testing.assert_close(generic, ref, rtol=0, atol=tol)
        torch.testing.assert_close(fast, ref, rtol=0, atol=tol)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".off", ".stl"])
def test_meshes_load_from_files_with_trimesh(tmp_path, suffix):
    shape = trimesh.creation.capsule(height=1.0, radius=0.4)
    path = tmp_path / f"shape{suffix}"
    shape.export(path)
    g = MeshDualGraph()(from_trimesh(trimesh.load(path, force="mesh")))
    assert g.num_nodes == len(shape.faces)
    # a sum of float32 areas over the whole shape against trimesh's float64 total
    np.testing.assert_allclose(g.area.sum().item(), shape.area, rtol=1e-4)


def test_vertex_values_move_to_faces_and_back_by_their_rules():
    from sphgnn.graph import face_to_vertex, vertex_to_face

    data = from_trimesh(shapes()["torus"])
    pos, face = data.pos.double(), data.face
    a, b = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64), 0.7
    linear = pos @ a + b  # linear in space: a face's mean is the value at its centroid, exactly
    dual = mesh_dual_graph(pos, face)
    torch.testing.assert_close(vertex_to_face(linear, face), dual.pos @ a + b)
    labels = torch.tensor([4, 4, 9, 1, 2, 3])
    tri = torch.tensor([[0, 1, 3], [1, 2, 4], [2, 0, 5]])  # faces: corners (0,1,2) (1,2,0) (3,4,5)
    assert vertex_to_face(labels, tri).tolist() == [4, 4, 1]  # majority, majority, smallest of 3
    constant = torch.full((face.size(1), 2), 3.5, dtype=torch.float64)
    torch.testing.assert_close(  # a constant stays constant
        face_to_vertex(constant, face, dual.area, pos.size(0)),
        torch.full((pos.size(0), 2), 3.5, dtype=torch.float64),
    )
    # area-weighted: <face_to_vertex(f), vertex mass> equals <f, face area>
    values = torch.randn(face.size(1), dtype=torch.float64)
    mass = torch.zeros(pos.size(0), dtype=torch.float64).index_add_(
        0, face.reshape(-1), dual.area.repeat(3)
    )
    back = face_to_vertex(values, face, dual.area, pos.size(0))
    torch.testing.assert_close((back * mass).sum(), 3 * (values * dual.area).sum())
    with pytest.raises(ValueError, match="values must be floats"):
        face_to_vertex(labels[:3], tri, torch.ones(3), 6)


def test_the_dual_graph_keeps_what_it_does_not_replace():
    data = from_trimesh(shapes()["capsule"])
    vertices, faces = data.pos.size(0), data.face.size(1)
    data.x = torch.randn(vertices, 5)  # per-vertex features
    data.seg = torch.randint(0, 3, (vertices,))  # per-vertex labels
    data.y = torch.tensor([7])  # a graph-level class
    data.name = "capsule"
    dual = MeshDualGraph()(data)
    assert dual.x.shape == (faces, 5) and dual.seg.shape == (faces,)
    torch.testing.assert_close(dual.x, data.x[data.face.t()].mean(1))
    assert dual.seg.dtype == torch.long and int(dual.y) == 7 and dual.name == "capsule"
    assert dual.pos.shape == (faces, 3) and "face" not in dual  # the mesh's own are replaced
    assert dual.x.size(0) == dual.num_nodes  # features on the nodes: batches keep them aligned
    batch = Batch.from_data_list([dual, dual])
    assert batch.x.shape == (2 * faces, 5) and batch.y.tolist() == [7, 7]


def test_an_open_mesh_has_empty_slots_that_read_zeros():
    from sphgnn.testing import reference_conv

    closed = from_trimesh(shapes()["capsule"])
    face = closed.face[:, 1:]  # one triangle removed: a hole with three boundary edges
    with pytest.raises(ValueError, match="open mesh: the edge lies on one face only"):
        mesh_dual_graph(closed.pos, face)
    g = MeshDualGraph(open_boundary=True)(Data(pos=closed.pos, face=face))
    faces = face.size(1)
    assert g.num_nodes == faces and g.edge_index.size(1) == 3 * faces - 3
    assert "nbr" not in g and "rev" not in g  # no full table: the fast path cannot be fed
    assert torch.bincount(g.edge_index[1], minlength=faces).min() == 2  # three faces lost a slot
    conv = MeshConv(3, 4).double()
    x = torch.randn(faces, 3, dtype=torch.float64)
    torch.testing.assert_close(
        conv(x, g.edge_index, g.edge_type),
        reference_conv(conv, x, g.edge_index, g.edge_type),  # empty slots read zeros
        rtol=0,
        atol=1e-12,
    )
    closed_graph = MeshDualGraph(open_boundary=True)(closed)  # a closed mesh: unchanged
    assert torch.equal(closed_graph.nbr, mesh_dual_graph(closed.pos, closed.face).nbr)


def test_removing_edges_drops_the_full_slot_tables():
    g = MeshDualGraph()(from_trimesh(shapes()["torus"]))
    every = torch.ones(g.edge_index.size(1), dtype=torch.bool)
    assert torch.equal(g.edge_subgraph(every).nbr, g.nbr)  # nothing removed: still true
    fewer = every.clone()
    fewer[0] = False
    sub = g.edge_subgraph(fewer)
    assert "nbr" not in sub and sub.edge_index.size(1) == g.edge_index.size(1) - 1


def test_normals_and_areas_follow_the_transforms_after_the_dual_graph_or_are_refused_stale():
    import torch_geometric.transforms as T

    from sphgnn.graph import RefreshGeometry

    shape = from_trimesh(trimesh.creation.capsule(height=1.0, radius=0.4))
    shape.pos = shape.pos.double()
    matrix = torch.tensor([[1.2, 0.3, 0.0], [-0.2, 0.9, 0.4], [0.1, 0.0, 1.5]], dtype=torch.float64)
    shift = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    moved = shape.clone()
    moved.pos = T.LinearTransformation(matrix)(moved.clone()).pos + shift
    reference = mesh_dual_graph(moved.pos, moved.face)  # built from the moved mesh itself
    g = MeshDualGraph()(shape.clone())
    g = T.LinearTransformation(matrix)(g)
    g.pos = g.pos + shift
    with pytest.raises(ValueError, match="pos has moved since normal and area"):
        g.validate()
    g = RefreshGeometry()(g)
    torch.testing.assert_close(g.pos, reference.pos)
    torch.testing.assert_close(g.normal, reference.normal, rtol=0, atol=1e-10)
    torch.testing.assert_close(g.area, reference.area, rtol=1e-10, atol=0)
    g.validate()
    torch.manual_seed(0)
    jittered = T.RandomJitter(0.01)(MeshDualGraph()(shape.clone()))
    with pytest.raises(ValueError, match="not affine"):
        jittered.refresh_geometry()
    flipped = T.RandomFlip(axis=1, p=1.0)(MeshDualGraph()(shape.clone()))
    with pytest.raises(ValueError, match="mirrored"):
        flipped.refresh_geometry()


def test_an_oriented_layer_on_one_orientation_class_warns_once():
    import warnings

    g = MeshDualGraph()(from_trimesh(trimesh.creation.box()))  # a plain mesh: all class 0
    conv = OrientedMeshConv(3, 2)
    x = torch.randn(g.num_nodes, 3)
    with pytest.warns(UserWarning, match="one orientation class only"):
        conv(x, g.edge_index, g.edge_type, orientation=g.orientation)
    fast = OrientedMeshConv(3, 2)
    with pytest.warns(UserWarning, match="as MeshConv would"):
        fast(x, nbr=g.nbr, orientation=g.orientation)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        conv(x, g.edge_index, g.edge_type, orientation=g.orientation)  # once per layer
        h = MeshHierarchy(from_trimesh(trimesh.creation.box()), 1).graph(1)  # two classes
        OrientedMeshConv(3, 2)(torch.randn(h.num_nodes, 3), nbr=h.nbr, orientation=h.orientation)


def test_north_slots_follow_the_geometry_not_the_files_vertex_order():
    base = from_trimesh(shapes()["capsule"])
    rolled = base.clone()
    shift = torch.randint(0, 3, (base.face.size(1),), generator=torch.Generator().manual_seed(0))
    order = (torch.arange(3)[:, None] + shift[None]) % 3
    rolled.face = base.face.gather(0, order)  # each face listed from another vertex
    native = [mesh_dual_graph(m.pos, m.face) for m in (base, rolled)]
    north = [mesh_dual_graph(m.pos, m.face, labelling="north") for m in (base, rolled)]
    assert not torch.equal(native[0].nbr, native[1].nbr)  # the file order decides
    assert torch.equal(north[0].nbr, north[1].nbr) and torch.equal(north[0].rev, north[1].rev)
    assert torch.equal(north[0].edge_index, north[1].edge_index)
    assert set(north[0].orientation.tolist()) == {0, 1}  # apex up, edge up: two classes
    assert torch.equal(native[0].orientation, torch.zeros_like(native[0].orientation))
    torch.testing.assert_close(north[0].normal, native[0].normal)  # same faces, same winding
    x = torch.randn(base.face.size(1), 3)
    conv = OrientedMeshConv(3, 2)
    g0, g1 = north
    torch.testing.assert_close(
        conv(x, nbr=g0.nbr, orientation=g0.orientation),
        conv(x, nbr=g1.nbr, orientation=g1.orientation),
    )
    with pytest.raises(ValueError, match="labelling must be one of"):
        MeshDualGraph(labelling="canonical")


def _north_and_native_deviation(m):
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces)
    normals = mesh.face_normals(v, f)
    shift, classes = mesh.north_frames(v, f, normals)
    rolled = np.take_along_axis(f, (np.arange(3) + shift[:, None]) % 3, axis=1)
    north = np.abs(mesh.frame_deviation(v, rolled, classes, normals))
    native = np.abs(mesh.frame_deviation(v, f, np.ones(len(f)), normals))
    return north, native, np.abs(normals[:, 2]) > 1 - 1e-9  # horizontal: no north there


def test_north_frames_on_a_user_mesh_point_north_as_on_the_sphere():
    # measured as on the sphere (mesh.north_deviation: 32.8 degrees at most at level 5)
    north, native, _ = _north_and_native_deviation(shapes()["capsule"])
    assert north.max() < 27 and native.max() > 170  # the file's order points anywhere
    north, _, horizontal = _north_and_native_deviation(trimesh.creation.cylinder(0.5, 2.0))
    assert north[~horizontal].max() < 2  # upright side faces: up is north
    assert horizontal.any()  # the caps have no north: their frames take +x instead
    # the sign: a face whose up is turned by theta counter-clockwise (seen from its normal, +x)
    # from north (-z) deviates by -theta; an inverted face's up is the opposite
    for theta in (-50.0, -10.0, 0.0, 20.0, 70.0):
        t = np.radians(theta)
        up = np.array([0.0, np.sin(t), -np.cos(t)])  # north turned towards +y
        side = np.array([0.0, -np.cos(t), -np.sin(t)])  # up turned clockwise: winds to +x
        triangle = np.stack([-side, side, up])
        args = (triangle, np.array([[0, 1, 2]]), np.array([1]), np.array([[1.0, 0, 0]]))
        assert mesh.frame_deviation(*args) == pytest.approx([-theta])
    inverted = mesh.frame_deviation(triangle, np.array([[0, 1, 2]]), [-1], np.array([[1.0, 0, 0]]))
    assert inverted == pytest.approx([180 - 70.0])


def test_a_star_shaped_mesh_is_coarsened_below_its_own_resolution():
    from sphgnn.remesh import remesh_error, star_remesh

    capsule = from_trimesh(trimesh.creation.capsule(height=1.0, radius=0.4))  # 4096 faces
    h = star_remesh(capsule.pos, capsule.face, 4)
    assert h.num_nodes == 20 * 4**4 and h.graph(0).num_nodes == 20  # pools down to 20 faces
    errors = [
        remesh_error(capsule.pos, capsule.face, h, level)["mean_relative"] for level in (2, 3, 4)
    ]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.005, errors  # finer: closer
    volume = trimesh.Trimesh(h.pos.double().numpy(), h.face_4.t().numpy()).volume
    assert volume == pytest.approx(
        trimesh.creation.capsule(height=1.0, radius=0.4).volume, rel=0.03
    )
    x = torch.randn(h.num_nodes, 3)
    conv, pool = OrientedMeshConv(3, 2), MeshPool("max")
    for level in range(4, 0, -1):  # a mesh UNet's encoder runs on it
        g = h.graph(level)
        x = pool(conv(x, nbr=g.nbr, orientation=g.orientation)).repeat(1, 3)[:, :3]
    assert x.shape == (20, 3)  # pooled to the 20 faces of level 0
    torus = from_trimesh(trimesh.creation.torus(major_radius=1.0, minor_radius=0.3))
    with pytest.raises(ValueError, match="not star-shaped around"):
        star_remesh(torus.pos, torus.face, 2)
