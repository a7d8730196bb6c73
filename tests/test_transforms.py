"""Augmentations keep colour and depth aligned and never interpolate depth."""

import numpy as np
import pytest
import torch

from sphgnn import mesh, sampling
from sphgnn.data import SyntheticPanoramas, ToSphere, masked_mean_pool
from sphgnn.data.transforms import (
    ColorJitter,
    Compose,
    RandomFlip,
    RandomRotation,
    RandomYaw,
    resize,
    rotate,
    rotation_matrix,
    training_transforms,
)

H, W = 32, 64


def aligned_pair():
    """Colour whose red channel encodes the depth value: alignment is checkable pixel by pixel."""
    rng = np.random.default_rng(0)
    depth = rng.integers(1, 200, (H, W)).astype(np.float32) / 20
    depth[5:9, 10:20] = 0  # an invalid patch
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = (depth * 20).astype(np.uint8)
    return rgb, depth


def assert_aligned(rgb, depth):
    np.testing.assert_array_equal(rgb[..., 0], (depth * 20).astype(np.uint8))


@pytest.mark.parametrize("transform", [RandomYaw(), RandomFlip(p=1.0)])
def test_yaw_and_flip_are_exact_and_aligned(transform):
    rgb, depth = aligned_pair()
    out_rgb, out_depth = transform(rgb, depth, np.random.default_rng(1))
    assert_aligned(out_rgb, out_depth)
    assert sorted(out_depth.ravel()) == sorted(depth.ravel())  # a permutation of pixels


def test_yaw_is_a_rotation_of_the_sphere():
    rgb, depth = aligned_pair()
    _, yawed = RandomYaw()(rgb, depth, np.random.default_rng(3))
    shift = int(np.argmax([np.array_equal(np.roll(depth, k, 1), yawed) for k in range(W)]))
    angle = (
        2 * np.pi * shift / W
    )  # rolling right by k columns turns the view by -k columns of longitude
    turned, turned_depth = rotate(rgb, depth, rotation_matrix([0, 0, 1], -angle))
    np.testing.assert_array_equal(turned_depth, yawed)


def test_rotation_never_interpolates_depth_and_stays_aligned():
    rgb, depth = aligned_pair()
    out_rgb, out_depth = RandomRotation(60)(rgb, depth, np.random.default_rng(2))
    assert set(np.unique(out_depth)) <= set(np.unique(depth))  # nearest only: no new depth values
    assert (out_depth == 0).any()  # the invalid patch moved with the image, still invalid


def test_rotation_moves_colour_and_depth_together_as_the_sphere_turns():
    a = np.array([0.5, 0.3, 0.8])
    field = lambda d: 2.0 + d @ a  # noqa: E731  a smooth signal on the sphere
    dirs = sampling.pixel_directions(4 * H, 4 * W)
    depth = field(dirs).astype(np.float32)
    rgb = np.repeat((depth[..., None] * 60).astype(np.uint8), 3, axis=2)
    R = rotation_matrix([1, -2, 0.5], 1.1)
    out_rgb, out_depth = rotate(rgb, depth, R)
    expect = field(dirs @ R.T)  # output direction d shows the input at R d
    assert np.abs(out_depth - expect).max() < 0.06  # within a pixel of the smooth field
    assert np.abs(out_rgb[..., 0] / 60.0 - expect).max() < 0.06


def test_rotation_by_identity_and_inverse():
    rgb, depth = aligned_pair()
    same_rgb, same_depth = rotate(rgb, depth, np.eye(3))
    np.testing.assert_array_equal(same_depth, depth)
    assert np.abs(same_rgb.astype(int) - rgb.astype(int)).max() <= 1
    R = rotation_matrix([1, 2, 3], 0.4)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_colour_jitter_leaves_depth_alone():
    rgb, depth = aligned_pair()
    out_rgb, out_depth = ColorJitter()(rgb, depth, np.random.default_rng(0))
    assert out_depth is depth and out_rgb.dtype == np.uint8 and out_rgb.shape == rgb.shape


def test_resize_uses_nearest_for_depth():
    rgb, depth = aligned_pair()
    for h, w in ((16, 32), (64, 128)):
        r, d = resize(rgb, depth, h, w)
        assert r.shape == (h, w, 3) and d.shape == (h, w)
        assert set(np.unique(d)) <= set(np.unique(depth))


def test_training_transforms_compose():
    t = training_transforms(rotation_degrees=10)
    assert [type(s).__name__ for s in t.transforms] == [
        "RandomYaw",
        "RandomFlip",
        "ColorJitter",
        "RandomRotation",
    ]
    rgb, depth = aligned_pair()
    out = t(rgb, depth, np.random.default_rng(0))
    assert out[0].shape == rgb.shape and out[1].shape == depth.shape


def _shift_of(out: np.ndarray, depth: np.ndarray) -> int | None:
    """The column roll that turns ``depth`` into ``out``, if there is one."""
    return next(
        (k for k in range(depth.shape[1]) if np.array_equal(np.roll(depth, k, 1), out)), None
    )


def test_yaw_rolls_by_a_uniformly_random_whole_column_count():
    rgb, depth = aligned_pair()  # no two columns alike: the roll is identifiable
    shifts = [
        _shift_of(RandomYaw()(rgb, depth, np.random.default_rng(s))[1], depth) for s in range(40)
    ]
    assert None not in shifts  # always an exact roll (a resampling would fail here)
    assert (
        len(set(shifts)) > 20 and sum(k == 0 for k in shifts) < 4
    )  # an identity would give 0 every time


def test_flip_mirrors_longitude_with_probability_p():
    rgb, depth = aligned_pair()
    out_rgb, out_depth = RandomFlip(p=1.0)(rgb, depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out_depth, depth[:, ::-1])
    np.testing.assert_array_equal(out_rgb, rgb[:, ::-1])
    assert not np.array_equal(out_depth, depth)
    for p, low, high in ((0.0, 0, 0), (0.5, 70, 130), (1.0, 200, 200)):
        flips = sum(
            not np.array_equal(RandomFlip(p)(rgb, depth, np.random.default_rng(s))[1], depth)
            for s in range(200)
        )
        assert low <= flips <= high, (p, flips)  # 0.5: 100 +- 30 is beyond 4 standard deviations


def test_colour_jitter_changes_colour_by_its_factors_and_only_by_them():
    rng = np.random.default_rng(0)
    rgb = rng.integers(40, 200, (H, W, 3)).astype(np.uint8)
    depth = np.ones((H, W), np.float32)
    none = ColorJitter(brightness=0.0, contrast=0.0, saturation=0.0, gamma=(1.0, 1.0))
    assert (
        np.abs(none(rgb, depth, rng)[0].astype(int) - rgb).max() <= 1
    )  # factors of 1: identity up to rounding
    ratios = []
    for s in range(30):  # brightness only: every pixel scales by one factor in [0.8, 1.2]
        out = ColorJitter(brightness=0.2, contrast=0.0, saturation=0.0, gamma=(1.0, 1.0))(
            rgb, depth, np.random.default_rng(s)
        )[0]
        ratio = out.astype(float).mean() / rgb.astype(float).mean()
        assert 0.79 < ratio < 1.21
        ratios.append(ratio)
    assert np.std(ratios) > 0.05  # really random (an identity gives 1.0 every time)
    gray = np.repeat(rgb[..., :1], 3, axis=2)  # saturation leaves gray alone and changes colour
    sat = ColorJitter(brightness=0.0, contrast=0.0, saturation=0.5, gamma=(1.0, 1.0))
    assert np.abs(sat(gray, depth, np.random.default_rng(1))[0].astype(int) - gray).max() <= 1
    assert np.abs(sat(rgb, depth, np.random.default_rng(1))[0].astype(int) - rgb).mean() > 2
    mild = rng.integers(90, 160, (H, W, 3)).astype(np.uint8)  # far from clipping at 1.5
    for s in range(5):  # about each pixel's own gray (its channels' mean), which stays
        out = sat(mild, depth, np.random.default_rng(s))[0].astype(float)
        assert np.abs(out.mean(axis=2) - mild.astype(float).mean(axis=2)).max() <= 0.75


def test_compose_applies_every_transform_in_order():
    rgb, depth = aligned_pair()
    add = lambda k: lambda r, d, rng: (r + k, d * 2 + k)  # noqa: E731  non-commuting steps
    out_rgb, out_depth = Compose([add(1), add(3)])(rgb, depth, None)
    np.testing.assert_array_equal(out_depth, (depth * 2 + 1) * 2 + 3)
    np.testing.assert_array_equal(out_rgb, rgb + 4)


def test_training_augmentation_changes_each_sample_by_seed_epoch_and_index():
    ds = SyntheticPanoramas(
        "train", sizes=(3, 0, 0), height=H, width=W, transform=training_transforms()
    )
    plain = SyntheticPanoramas("train", sizes=(3, 0, 0), height=H, width=W)
    first = [ds[i] for i in range(3)]
    for i in range(3):
        assert not torch.equal(first[i]["rgb"], plain[i]["rgb"])  # augmented
        assert torch.equal(
            ds[i]["gt"], first[i]["gt"]
        )  # the same (seed, epoch, index): the same sample
    ds.set_epoch(1)
    assert all(
        not torch.equal(ds[i]["gt"], first[i]["gt"]) for i in range(3)
    )  # a new epoch: new draws
    ds.set_epoch(0)
    assert torch.equal(ds[0]["rgb"], first[0]["rgb"])


def test_masked_mean_pool():
    values = np.array([1.0, 3.0, 0.0, 0.0, 0, 0, 0, 0], np.float32)
    valid = np.array([1, 1, 0, 0, 0, 0, 0, 0], bool)
    v, m = masked_mean_pool(values, valid, 1)
    np.testing.assert_array_equal(v, [2.0, 0.0])
    np.testing.assert_array_equal(m, [True, False])


@pytest.mark.parametrize("labelling", [None, *mesh.LABELLINGS])
def test_to_sphere_layout_targets_and_masks(labelling):
    mr, tr = 3, 1
    rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 3.0, np.float32)
    depth[: H // 4] = 0.0  # the ceiling has no depth
    depth[H // 4 : H // 2] = 20.0  # beyond max_depth
    kwargs = {} if labelling is None else {"labelling": labelling}
    labelling = labelling or mesh.DEFAULT_LABELLING  # the one default of ToSphere and the models
    s = ToSphere(mr, tr, stages=(0, 1, 2), max_depth=16, **kwargs)(rgb, depth, "pano")
    x = s["x"].numpy()
    np.testing.assert_allclose(
        x, sampling.equirect_to_sphere(rgb, mr, tr=tr, labelling=labelling) / 255.0, rtol=1e-6
    )
    for stage, (d, m) in enumerate(zip(s["depth"], s["mask"])):
        assert d.shape == m.shape == (mesh.num_faces(mr - stage), 4**tr) and m.dtype == torch.bool
        assert torch.all(d[m] == 3.0) and torch.all(d[~m] == 0)  # masked mean of valid children
        assert 0 < m.float().mean() < 1
    # a coarser face is valid exactly when one of its descendants at SR is (in the index order)
    fine_valid = sampling.unpack_subfaces(s["mask"][0].numpy(), tr, labelling).reshape(-1)
    coarse_valid = sampling.unpack_subfaces(s["mask"][2].numpy(), tr, labelling).reshape(-1)
    np.testing.assert_array_equal(coarse_valid, fine_valid.reshape(-1, 16).any(1))
    assert s["gt"].shape == (H, W) and s["name"] == "pano"
    with pytest.raises(ValueError, match="stages must lie in 0..mr=3"):
        ToSphere(3, 1, stages=(4,))
