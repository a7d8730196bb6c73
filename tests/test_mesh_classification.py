"""scripts/mesh_classification.py: sphgnn layers in a plain PyG model learn to tell shapes apart."""

import json
import subprocess
import sys

import mesh_classification as ex  # scripts/ is on the test path (setup.cfg)
import numpy as np
import pytest
import torch

from sphgnn import mesh

SCRIPT = ex.__file__


def test_shapes_are_deterministic_remeshed_and_rotation_invariant():
    a, b = ex.make_dataset(4, seed=3, level=2), ex.make_dataset(4, seed=3, level=2)
    for s, t in zip(a, b):
        assert torch.equal(s.x, t.x) and torch.equal(s.y, t.y)
    assert [int(s.y) for s in a] == [0, 1, 2, 3]  # classes in turn
    shape = ex.primitive("box", np.random.default_rng(0))

    d = mesh.icosphere(2)[0]
    v = ex.radial_remesh(shape, d)
    offsets = np.einsum("fi,fi->f", shape.face_normals, shape.triangles[:, 0])
    outside = (v @ shape.face_normals.T - offsets).max(axis=1)  # 0 on the surface of a convex mesh
    np.testing.assert_allclose(outside, 0, atol=1e-9)
    faces, nbr = mesh.icosphere(2, "north")[1], mesh.neighbours(2, "north")[0]
    rotation = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    # float32 features of rotated float64 vertices (angles and lengths, O(1) values)
    np.testing.assert_allclose(
        ex.face_features(v @ rotation.T, faces, nbr), ex.face_features(v, faces, nbr), atol=1e-4
    )


@pytest.mark.slow
def test_it_learns_well_above_chance_in_about_a_minute():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--json"], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["accuracy"] >= 0.75 > 3 * result["chance"] - 0.01  # chance is 0.25
    assert (result["train"], result["epochs"], result["init"]) == (240, 12, "torch")  # the budget
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), "--epochs", "0"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "--epochs must be at least 1" in bad.stderr
