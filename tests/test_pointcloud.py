"""Depth -> points and coloured PLY files."""

import numpy as np
import pytest
import trimesh

from sphgnn import mesh
from sphgnn import sampling as S
from sphgnn.pointcloud import equirect_to_points, sphere_to_points, write_ply


def _cube_depth(directions, a):
    """Range from the centre of an empty cube of half-size a: a / max(|x|, |y|, |z|)."""
    return a / np.abs(directions).max(axis=-1)


def test_sphere_points_are_direction_times_depth():
    level = 3
    depth = np.linspace(1, 3, mesh.num_faces(level))
    depth[5] = 0  # invalid faces are dropped
    pts, col = sphere_to_points(depth, np.zeros((len(depth), 3), np.uint8))
    assert pts.shape == (len(depth) - 1, 3) and col.shape == (len(depth) - 1, 3)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), np.delete(depth, 5))
    np.testing.assert_allclose(
        pts / np.linalg.norm(pts, axis=1, keepdims=True),
        np.delete(mesh.face_centers(level), 5, axis=0),
    )


def test_equirect_points_of_a_cube_room_lie_on_its_planes():
    h, w, a = 64, 128, 1.5
    depth = _cube_depth(S.pixel_directions(h, w), a)
    depth[0, :3] = 0
    depth[1, 0] = np.nan
    pts, col = equirect_to_points(depth, np.full((h, w, 3), 0.5))
    assert len(pts) == h * w - 4 and col.dtype == np.uint8 and np.all(col == 128)
    np.testing.assert_allclose(np.abs(pts).max(axis=1), a)
    # the first kept point is in the top row:
    # on the ceiling, z = -a in the paper's frame, +a with z_up
    up, _ = equirect_to_points(depth, z_up=True)
    assert pts[0, 2] == pytest.approx(-a) and up[0, 2] == pytest.approx(a)
    np.testing.assert_allclose(up, pts * [1, -1, -1])


def test_ply_roundtrip_with_colours_and_up_axis(tmp_path):
    pts = np.random.default_rng(0).normal(size=(50, 3))
    col = np.random.default_rng(1).integers(0, 255, (50, 3)).astype(np.uint8)
    path = write_ply(tmp_path / "sub" / "cloud.ply", pts, col, z_up=True)
    header = path.read_bytes().split(b"end_header")[0]
    assert b"up axis +z" in header and b"element vertex 50" in header and b"metres" in header
    loaded = trimesh.load(path)
    np.testing.assert_allclose(loaded.vertices, pts, atol=1e-6)
    np.testing.assert_array_equal(loaded.colors[:, :3], col)
    assert [p.name for p in path.parent.iterdir()] == ["cloud.ply"]  # no temporary file left


def test_bad_input():
    with pytest.raises(ValueError, match="depth must have 20 \\* 4\\*\\*level rows"):
        sphere_to_points(np.ones(81))
    with pytest.raises(ValueError, match=r"colors must have shape \[80, 3\]"):
        sphere_to_points(np.ones(80), np.zeros((80, 4), np.uint8))
    with pytest.raises(ValueError, match="width == 2 \\* height"):
        equirect_to_points(np.ones((10, 30)))
    with pytest.raises(ValueError, match=r"points must have shape \[N, 3\]"):
        write_ply("/tmp/never.ply", np.ones((4, 2)))
