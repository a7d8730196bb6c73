"""Synthetic panoramas against geometry, and the data set built on them."""

import numpy as np
import pytest
import torch

from sphgnn.data import SyntheticPanoramas, ToSphere, render_panorama
from sphgnn.data.synthetic import Box, Cylinder, Scene, Window, render
from sphgnn.pointcloud import equirect_to_points

H, W = 64, 128


def to_world(points, scene):
    """Camera frame (x forward, y right, z down) -> world (Z up), as the renderer defines it."""
    c, s = np.cos(scene.yaw), np.sin(scene.yaw)
    fx, fy, fz = points[:, 0], -points[:, 1], -points[:, 2]
    return np.stack([c * fx - s * fy, s * fx + c * fy, fz], 1) + np.asarray(scene.camera)


def test_centre_of_an_empty_cube():
    a = 1.7
    scene = Scene(rooms=(Box((-a, -a, -a), (a, a, a)),), camera=(0.0, 0.0, 0.0), yaw=0.0)
    rgb, depth = render(scene, 2 * H, 2 * W)
    assert rgb.shape == (2 * H, 2 * W, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    from sphgnn.sampling import pixel_directions

    d = pixel_directions(2 * H, 2 * W)
    # range to the cube: a / max |d| (float32 depth)
    np.testing.assert_allclose(depth, a / np.abs(d).max(axis=2), rtol=1e-5)
    # the pixel centres nearest the face centres and the corners are within a pixel of them
    # (2e-3 and 2e-2 at this resolution); toward the corners a * sqrt(3)
    assert depth.min() == pytest.approx(a, rel=2e-3)
    assert depth.max() == pytest.approx(a * np.sqrt(3), rel=2e-2) and depth.max() <= a * np.sqrt(3)


def test_points_of_an_empty_box_room_lie_on_its_six_planes():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([4.0, 3.0, 2.5])
    scene = Scene(rooms=(Box(tuple(lo), tuple(hi)),), camera=(1.3, 1.1, 1.4), yaw=0.7)
    _, depth = render(scene, H, W)
    assert (depth > 0).all()
    world = to_world(equirect_to_points(depth)[0], scene)
    distance_to_planes = np.minimum(np.abs(world - lo), np.abs(world - hi)).min(axis=1)
    assert distance_to_planes.max() < 1e-4
    assert np.all(world > lo - 1e-4) and np.all(world < hi + 1e-4)
    # the centre column looks along (cos yaw, sin yaw): the horizon pixel there hits that wall
    forward = np.array([np.cos(0.7), np.sin(0.7)])
    t_wall = np.min(
        np.where(
            forward > 0,
            (hi[:2] - scene.camera[:2]) / forward,
            (lo[:2] - scene.camera[:2]) / forward,
        )
    )
    horizon = 0.5 * (
        depth[H // 2 - 1, W // 2 - 1 : W // 2 + 1].mean()
        + depth[H // 2, W // 2 - 1 : W // 2 + 1].mean()
    )
    assert horizon == pytest.approx(t_wall, rel=0.02)  # two pixels' mean beside the wall point
    # the floor (Z = 0) is at the bottom of the panorama, the ceiling at the top
    # float32 depth times float64 directions, metres
    assert np.allclose(world[-W:, 2], 0, atol=1e-4) and np.allclose(world[:W, 2], 2.5, atol=1e-4)


def test_furniture_windows_and_l_shape():
    room = (Box((0.0, 0.0, 0.0), (4.0, 4.0, 2.5)), Box((3.5, 1.0, 0.0), (7.0, 3.0, 2.5)))
    table = Box((1.0, 2.5, 0.0), (2.0, 3.5, 0.8))
    pillar = Cylinder(3.0, 0.8, 0.2, 2.5)
    window = Window(axis=0, value=0.0, u=(1.0, 3.0), z=(0.8, 2.0))
    scene = Scene(rooms=room, camera=(2.0, 2.0, 1.5), furniture=(table, pillar), windows=(window,))
    _, depth = render(scene, 128, 256)
    world = to_world(equirect_to_points(depth)[0], scene)
    on_table = (np.abs(world[:, 2] - 0.8) < 1e-4) & (world[:, 0] > 1.0) & (world[:, 0] < 2.0)
    assert on_table.sum() > 10
    assert (np.abs(np.hypot(world[:, 0] - 3.0, world[:, 1] - 0.8) - 0.2) < 1e-4).sum() > 10
    assert (world[:, 0] > 6.99).sum() > 10  # seen through the opening into the second box
    assert 0 < (depth == 0).mean() < 0.2  # the window is invalid depth
    from sphgnn.sampling import pixel_directions

    d = pixel_directions(128, 256)
    behind = depth == 0
    assert np.all(d[behind][:, 0] < 0)  # the camera looks along +X: the window on X = 0 is behind


def test_same_seed_is_bit_identical_and_seeds_differ():
    a = render_panorama(3, 7, H, W)
    b = render_panorama(3, 7, H, W)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(render_panorama(3, 8, H, W)[1], a[1])
    assert not np.array_equal(render_panorama(4, 7, H, W)[1], a[1])


@pytest.mark.parametrize("index", range(8))
def test_random_scenes_are_plausible_rooms(index):
    rgb, depth = render_panorama(0, index, H, W)
    valid = depth > 0
    assert 0.7 < valid.mean() <= 1.0
    assert 0.3 < depth[valid].min() and depth[valid].max() < 20
    assert rgb.std() > 10  # textured and shaded, not flat


def test_dataset_splits_cache_and_loader(tmp_path):
    sizes = (3, 2, 2)
    names = {
        split: [
            SyntheticPanoramas(split, sizes=sizes, height=H, width=W).name(i)
            for i in range(sizes[k])
        ]
        for k, split in enumerate(("train", "val", "test"))
    }
    assert len(set(sum(names.values(), []))) == 7  # disjoint index ranges
    ds = SyntheticPanoramas(
        "val", sizes=sizes, height=H, width=W, cache_dir=tmp_path, memory_mb=0
    )  # nothing kept in memory: every read goes to the disk cache
    first = ds[1]
    assert len(list(tmp_path.glob("*.npz"))) == 1
    again = ds[1]
    assert torch.equal(first["gt"], again["gt"]) and torch.equal(first["rgb"], again["rgb"])
    assert torch.equal(first["gt"], torch.from_numpy(render_panorama(0, 4, H, W)[1]))
    (cached,) = tmp_path.glob("*.npz")
    for damage in (cached.read_bytes()[:100], b""):  # cut short by a full disk, or emptied
        cached.write_bytes(damage)
        assert torch.equal(ds[1]["gt"], first["gt"])  # rendered again, not a crash
        assert len(cached.read_bytes()) > 100  # and stored again
    np.savez(cached, rgb=np.zeros((H, W, 3), np.uint8), depth=np.zeros((H // 2, W // 2)))
    assert torch.equal(ds[1]["gt"], first["gt"])  # another size: not taken for this one
    with pytest.raises(IndexError):
        ds[2]
    with pytest.raises(ValueError, match="split must be one of"):
        SyntheticPanoramas("dev")


def test_rendered_panoramas_are_kept_in_memory_within_the_budget(monkeypatch):
    import sphgnn.data.synthetic as synthetic

    renders = []
    real = synthetic.render_panorama
    monkeypatch.setattr(synthetic, "render_panorama", lambda *a: renders.append(a[1]) or real(*a))
    one = H * W * 3 + H * W * 4  # uint8 colour and float32 depth
    ds = SyntheticPanoramas(
        "train", sizes=(3, 0, 0), height=H, width=W, memory_mb=2.5 * one / 2**20
    )
    first = [ds.read(i) for i in range(3)]
    again = [ds.read(i) for i in range(3)]
    assert renders == [0, 1, 2, 2]  # two kept (the budget holds 2.5), the third rendered again
    for (rgb, depth), (rgb2, depth2) in zip(first, again):
        assert np.array_equal(rgb, rgb2) and np.array_equal(depth, depth2)
    again[0][1][:] = -1.0  # a sample edited in place: the next read is not
    assert np.array_equal(ds.read(0)[1], first[0][1]) and renders == [0, 1, 2, 2]
    assert torch.equal(ds[0]["gt"], torch.from_numpy(real(0, 0, H, W)[1]))
    with pytest.raises(ValueError, match="memory_mb must be a size"):
        SyntheticPanoramas(memory_mb=-1)


def test_dataloader_with_two_workers():
    ds = SyntheticPanoramas(
        "train", sizes=(4, 0, 0), height=H, width=W, to_sphere=ToSphere(3, 1, (0, 1))
    )
    batches = list(torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2))
    assert len(batches) == 2
    assert batches[0]["x"].shape == (2, 1280, 12)
    assert [t.shape for t in batches[1]["depth"]] == [(2, 1280, 4), (2, 320, 4)]
    assert batches[1]["name"] == ["synthetic_s0_000002", "synthetic_s0_000003"]


def test_scene_parts_are_typed_and_each_one_reaches_the_render():
    from sphgnn.data.synthetic import Hole, Light, Surface

    a = 2.0
    room = (Box((-a, -a, -a), (a, a, a)),)
    base = Scene(rooms=room, camera=(0.0, 0.0, 0.0))
    rgb, depth = render(base, 32, 64)
    brighter = Scene(rooms=room, camera=(0.0, 0.0, 0.0), lights=(Light(0.0, 0.0, 1.5, 30.0),))
    assert render(brighter, 32, 64)[0].mean() > rgb.mean() + 5
    red = Scene(rooms=room, camera=(0.0, 0.0, 0.0), floor=Surface("plain", (1.0, 0.0, 0.0), 1.0))
    bottom = render(red, 32, 64)[0][-4:]  # the floor fills the bottom rows
    assert (bottom[..., 0] > 0).all() and (bottom[..., 1:] == 0).all()
    holed = Scene(rooms=room, camera=(0.0, 0.0, 0.0), dropout=(Hole(0.5, 0.5, 0.1),))
    holed_depth = render(holed, 32, 64)[1]
    assert holed_depth[16, 32] == 0 and holed_depth[16, 0] == depth[16, 0] > 0
    assert (depth > 0).all()
