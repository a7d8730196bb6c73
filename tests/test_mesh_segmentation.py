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
