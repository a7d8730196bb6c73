"""The icosphere as PyG graphs: layout, batching, and PyG's own layers running on it."""

import numpy as np
import pytest
import torch
from torch_geometric.data import Batch
from torch_geometric.loader import DataLoader
from torch_geometric.nn import RGCNConv

from sphgnn import mesh
from sphgnn.graph import SphereGraph, SphereHierarchy, sphere_graph


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
@pytest.mark.parametrize("level", [0, 2, 4])
def test_sphere_graph_layout(level, labelling):
    g = sphere_graph(level, labelling)
    F = 20 * 4**level
    assert isinstance(g, SphereGraph) and g.num_nodes == F
    assert (
        g.pos.shape == (F, 3) and g.edge_index.shape == (2, 3 * F) and g.edge_type.shape == (3 * F,)
    )
    torch.testing.assert_close(g.pos.norm(dim=1), torch.ones(F))
    # messages flow neighbour -> face, sorted by face then slot; edge_type is the slot
    assert torch.equal(g.edge_index[1], torch.arange(F).repeat_interleave(3))
    assert torch.equal(g.edge_type, torch.arange(3).repeat(F))
    nbr, rev = mesh.neighbours(level, labelling)
    assert torch.equal(g.edge_index[0].view(F, 3), torch.from_numpy(np.array(nbr)))
    assert torch.equal(g.nbr, torch.from_numpy(np.array(nbr)))
    # the graph is undirected as a set of edges
    fwd = set(map(tuple, g.edge_index.t().tolist()))
    assert fwd == {(j, i) for i, j in fwd}
    np.testing.assert_allclose(g.pos.numpy(), mesh.face_centers(level), atol=1e-7)


def test_rgcnconv_runs_on_sphere_graph():
    g = sphere_graph(2)
    conv = RGCNConv(4, 5, num_relations=3, aggr="add", root_weight=True)
    x = torch.randn(g.num_nodes, 4)
    out = conv(x, g.edge_index, g.edge_type)
    # with one neighbour per relation, RGCN (add) is W_root x_i + sum_k W_k x_{nbr[i, k]} + b
    expect = x @ conv.root + conv.bias + sum(x[g.nbr[:, k]] @ conv.weight[k] for k in range(3))
    torch.testing.assert_close(out, expect, rtol=1e-5, atol=1e-5)


def test_hierarchy_holds_every_level_and_cluster():
    h = SphereHierarchy(4)
    assert h.max_level == 4 and h.num_nodes == 20 * 4**4
    for level in range(5):
        g = h.graph(level)
        ref = sphere_graph(level)
        assert torch.equal(g.edge_index, ref.edge_index) and torch.equal(g.nbr, ref.nbr)
        torch.testing.assert_close(g.pos, ref.pos, rtol=0, atol=1e-6)  # centres from the vertices
    for level in range(1, 5):
        assert torch.equal(h.cluster(level), torch.arange(20 * 4**level) // 4)
    # one geometry, the finest vertices; no alias of the finest level for PyG's tools to corrupt
    assert h.pos.shape == (10 * 4**4 + 2, 3) and "edge_index" not in h
    h.validate()
    with pytest.raises(ValueError, match="level must be an integer in 1..4"):
        h.cluster(0)
    with pytest.raises(ValueError, match="level must be an integer in 0..4"):
        h.graph(5)


def test_graphs_are_their_own_copies_of_a_geometry_built_once():
    a, b = SphereHierarchy(3), SphereHierarchy(3)
    assert a.edge_index_2.data_ptr() != b.edge_index_2.data_ptr() and torch.equal(
        a.edge_index_2, b.edge_index_2
    )
    assert mesh.get_level(3) is mesh.get_level(3)  # the numpy geometry is cached
    sphere_graph(2).pos.mul_(2)
    a.nbr_1.zero_()
    torch.testing.assert_close(sphere_graph(2).pos.norm(dim=1), torch.ones(320))
    assert torch.equal(SphereHierarchy(3).nbr_1, sphere_graph(1).nbr) and sphere_graph(1).nbr.any()


def test_subgraph_keeps_the_slot_tables_true_or_drops_them():
    from sphgnn.nn import MeshConv

    g = sphere_graph(2, "north")
    conv = MeshConv(3, 2)
    x = torch.randn(g.num_nodes, 3)
    perm = torch.randperm(g.num_nodes)
    p = g.subgraph(perm)  # a permutation: nbr renumbered, both paths exact
    torch.testing.assert_close(conv(x[perm], nbr=p.nbr), conv(x, nbr=g.nbr)[perm])
    torch.testing.assert_close(conv(x[perm], p.edge_index, p.edge_type), conv(x, nbr=g.nbr)[perm])
    assert torch.equal(p.orientation, g.orientation[perm]) and torch.equal(p.rev, g.rev[perm])
    half = g.subgraph(torch.arange(g.num_nodes) < 100)  # faces lose neighbours: the tables go
    assert getattr(half, "nbr", None) is None and getattr(half, "rev", None) is None
    assert half.num_nodes == 100 and int(half.edge_index.max()) < 100
    with pytest.raises(ValueError, match=r"nbr must hold node indices 0..99"):
        conv(x[:100], nbr=torch.full((100, 3), -1))


def _assert_indices_inside_own_graph(batch, num_graphs, max_level):
    for level in range(max_level + 1):
        F = 20 * 4**level
        owner = torch.arange(num_graphs * F) // F  # node-major: graph after graph
        ei = batch[f"edge_index_{level}"]
        assert ei.shape == (2, 3 * F * num_graphs)
        assert torch.equal(owner[ei[0]], owner[ei[1]])
        assert torch.equal(owner[batch[f"nbr_{level}"]], owner[:, None].expand(-1, 3))
        local = ei % F  # each copy is the same graph as the single one
        assert torch.equal(local[:, : 3 * F], local[:, -3 * F :])
        if level:
            cl = batch[f"cluster_{level}"]
            parent_owner = torch.arange(num_graphs * F // 4) // (F // 4)
            assert torch.equal(parent_owner[cl], owner)
            assert torch.equal(cl, torch.arange(num_graphs * F) // 4)


def test_batch_from_data_list_offsets_every_level():
    b = Batch.from_data_list([SphereHierarchy(3) for _ in range(3)])
    assert b.num_graphs == 3 and b.max_level == 3 and b.labelling_name == "north"
    _assert_indices_inside_own_graph(b, 3, 3)
    g = b.graph(2)  # a level of a batch is the disjoint union of its copies
    assert g.num_nodes == 3 * 320 and g.nbr.max() == 3 * 320 - 1


def test_dataloader_batches_hierarchies_with_features():
    data = []
    for i in range(5):
        h = SphereHierarchy(2, labelling="native")
        h.x = torch.full((h.num_nodes, 2), float(i))
        data.append(h)
    sizes = []
    for batch in DataLoader(data, batch_size=2, shuffle=False):
        sizes.append(batch.num_graphs)
        _assert_indices_inside_own_graph(batch, batch.num_graphs, 2)
        assert torch.equal(batch.x[:, 0], batch.batch.float() + batch.x[0, 0])
    assert sizes == [2, 2, 1]


def test_plain_sphere_graph_batches():
    b = Batch.from_data_list([sphere_graph(1), sphere_graph(1)])
    assert torch.equal(b.nbr[80:] - 80, b.nbr[:80])
    assert torch.equal(b.edge_index[:, 240:] - 80, b.edge_index[:, :240])


def test_bad_arguments():
    with pytest.raises(ValueError, match="max_level must be an integer in 0..9"):
        SphereHierarchy(10)
    with pytest.raises(ValueError, match="labelling must be one of"):
        sphere_graph(1, labelling="x")


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
def test_orientation_attribute_is_the_mesh_class_and_survives_batching(labelling):
    g = sphere_graph(3, labelling)
    expect = torch.from_numpy((1 - mesh.orientation(3, labelling).astype(np.int64)) // 2)
    assert g.orientation.dtype == torch.int64 and torch.equal(g.orientation, expect)
    assert set(g.orientation.tolist()) == {0, 1}
    batch = Batch.from_data_list([g, sphere_graph(2, labelling), g])
    assert torch.equal(
        batch.orientation,
        torch.cat([g.orientation, sphere_graph(2, labelling).orientation, g.orientation]),
    )  # concatenated, never offset
    loader = DataLoader([g, g], batch_size=2)
    assert torch.equal(next(iter(loader)).orientation, g.orientation.repeat(2))
    h = Batch.from_data_list([SphereHierarchy(3, labelling)] * 2)
    for level in range(4):
        ref = sphere_graph(level, labelling).orientation
        assert torch.equal(h[f"orientation_{level}"], ref.repeat(2))
        assert torch.equal(h.graph(level).orientation, ref.repeat(2))


def test_pyg_transforms_that_corrupt_the_slots_are_refused_as_the_readme_says():
    import torch_geometric.transforms as T

    from sphgnn.nn import MeshConv

    conv = MeshConv(3, 2)
    x = torch.randn(320, 3)
    for transform, message in (
        (T.ToUndirected(), "edge_type must hold slots 0, 1 or 2"),
        (T.AddSelfLoops(), r"edge_type must have shape \[E\]"),
        (T.RemoveDuplicatedEdges(), "at most one incoming edge per slot"),
    ):
        g = transform(sphere_graph(2))
        with pytest.raises(ValueError, match=message):
            conv(x, g.edge_index, g.edge_type)
