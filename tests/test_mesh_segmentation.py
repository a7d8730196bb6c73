"""scripts/mesh_segmentation.py: per-vertex part labels on remeshed procedural shapes, learned by a
mesh UNet of sphgnn layers."""

import mesh_segmentation as ex  # scripts/ is on the test path (setup.cfg)
import numpy as np
import pytest
import torch


def test_parts_are_labelled_by_the_shapes_own_geometry_and_moved_to_the_faces():
    samples = ex.make_dataset(3, seed=0, level=2)
    for kind, s in zip(ex.SHAPES, samples):
        ends = float(s.y.float().mean())
        assert 0.05 < ends < 0.6, (kind, ends)  # both parts present
        assert s.y.shape == (s.num_nodes,) and s.x.shape == (s.num_nodes, 4)
    again = ex.make_dataset(3, seed=0, level=2)
    assert all(torch.equal(a.y, b.y) and torch.equal(a.x, b.x) for a, b in zip(samples, again))
    z = np.array([[0, 0, -1.0], [0, 0, 0.0], [0.5, 0, 1.0]])
    assert ex.part_labels("cylinder", z).tolist() == [1, 0, 1]
    assert ex.part_labels("cone", z).tolist() == [1, 0, 0]


@pytest.mark.slow
def test_the_unet_learns_the_parts_well_above_the_majority_class():
    result = ex.run(epochs=6, train=48, test=24, level=2)
    assert result["accuracy"] > result["majority"] + 0.1, result


def test_the_unet_runs_on_an_open_mesh_and_sees_its_boundary():
    import trimesh
    from torch_geometric.data import Batch, Data

    from sphgnn.graph import MeshHierarchy

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    base = Data(
        pos=torch.from_numpy(box.vertices).float(), face=torch.from_numpy(box.faces[1:].T.copy())
    )
    h = MeshHierarchy(base, 2, "north", open_boundary=True)  # 176 faces around a hole
    g = h.graph(2)
    h.x = torch.ones(g.num_nodes, 1)  # nothing but the topology tells the faces apart
    h.y = (torch.bincount(g.edge_index[1], minlength=g.num_nodes) < 3).long()  # on the hole
    batch = Batch.from_data_list([h])
    torch.manual_seed(0)
    model = ex.MeshSegmenter(1, 2, max_level=2, width=8)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    weight = torch.tensor([1.0, float((h.y == 0).sum() / (h.y == 1).sum())])  # balance the classes
    for _ in range(40):
        optimizer.zero_grad()
        torch.nn.functional.cross_entropy(model(batch), batch.y, weight=weight).backward()
        optimizer.step()
    model.eval()
    with torch.no_grad():
        guess = model(batch).argmax(1)
    recall = [float((guess[batch.y == c] == c).float().mean()) for c in (0, 1)]
    assert min(recall) > 0.9, recall  # the empty slots carry the boundary through the UNet
