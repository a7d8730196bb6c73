"""Sphere <-> panorama sampling: Eq. (1), exact location, resampling and its errors."""

import numpy as np
import pytest
import torch

from sphgnn import mesh
from sphgnn import sampling as S

H, W = 64, 128


def test_eq1_axes_and_pixel_centres():
    u, v = S.direction_to_pixel(
        np.array([[1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, -1.0], [0, 0, 1.0]]), H, W
    )
    np.testing.assert_allclose(u[:3], [W / 2, 3 * W / 4, W / 4])
    np.testing.assert_allclose(v, [H / 2, H / 2, H / 2, 0, H])  # the top row is z = -1
    d = S.pixel_directions(H, W)
    assert d.shape == (H, W, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), 1.0)
    assert np.all(d[0, :, 2] < -0.99) and np.all(d[-1, :, 2] > 0.99)
    # pixel centres at +0.5: the centre column pair straddles +x symmetrically
    np.testing.assert_allclose(d[H // 2, W // 2, 1], -d[H // 2, W // 2 - 1, 1])


def test_eq1_roundtrip_and_longitude_wrap():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(1000, 3))
    u, v = S.direction_to_pixel(xyz, H, W)
    assert np.all((u >= 0) & (u < W) & (v >= 0) & (v <= H))
    back = S.pixel_to_direction(u, v, H, W)
    np.testing.assert_allclose(back, xyz / np.linalg.norm(xyz, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(S.pixel_to_direction(u + W, v, H, W), back, atol=1e-12)
    # -x is the seam: just left and right of it land at both image edges
    u2, _ = S.direction_to_pixel(np.array([[-1.0, 1e-9, 0], [-1.0, -1e-9, 0]]), H, W)
    assert u2[0] > W - 1e-6 - 1 and u2[1] < 1e-6


@pytest.mark.parametrize("level", [0, 1, 2, 3, 5])
def test_locate_matches_brute_force(level):
    rng = np.random.default_rng(level)
    d = rng.normal(size=(3000, 3))
    found = S.locate(d, level)
    assert found.dtype == np.int64 and found.shape == (3000,)
    v, f = mesh.icosphere(level)
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    if level <= 3:  # test every face for every direction
        a, b, c = (v[f[:, k]][None] for k in range(3))
        inside = np.ones((len(d), len(f)), bool)
        for p, q in ((a, b), (b, c), (c, a)):
            inside &= (
                np.einsum(
                    "nfi,nfi->nf", np.broadcast_to(dn[:, None], inside.shape + (3,)), np.cross(p, q)
                )
                >= 0
            )
        assert np.all(inside.sum(1) == 1)  # random directions lie in exactly one face
        np.testing.assert_array_equal(inside.argmax(1), found)
    assert S.contains(d, found, level).all()


def test_locate_beats_nearest_centroid():
    level = 5
    d = np.random.default_rng(1).normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    nearest = np.argmax(d @ mesh.face_centers(level).T, axis=1)
    wrong = np.mean(nearest != S.locate(d, level))
    assert 0.01 < wrong < 0.2  # the nearest centroid is often wrong; locate is exact (above)
    assert not S.contains(d, nearest, level).all()


def _uv_image(h, w):
    v, u = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    return np.stack([u, v], axis=2)


@pytest.mark.parametrize("level", [3, 5])
def test_face_centres_read_their_own_uv(level):
    img = _uv_image(H, W)
    u, v = S.direction_to_pixel(mesh.face_centers(level), H, W)
    near = S.equirect_to_sphere(img, level, mode="nearest")
    np.testing.assert_array_equal(near[:, 0], np.floor(u) + 0.5)
    np.testing.assert_array_equal(near[:, 1], np.minimum(np.floor(v), H - 1) + 0.5)
    bil = S.equirect_to_sphere(img, level, mode="bilinear")
    inner = (u > 0.5) & (u < W - 0.5) & (v > 0.5) & (v < H - 0.5)  # not across the seam or a pole
    assert inner.mean() > 0.9
    np.testing.assert_allclose(bil[inner, 0], u[inner], atol=1 / 32)  # OpenCV's 1/32-pixel weights
    np.testing.assert_allclose(bil[inner, 1], v[inner], atol=1 / 32)


def _smooth_field(d):
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([1 + 0.5 * x, 2 + 0.3 * y * z - 0.2 * z, 0.7 * x * y + z], axis=-1)


def test_bilinear_wraps_the_seam_and_the_poles():
    h, w = 256, 512
    img = _smooth_field(S.pixel_directions(h, w)).astype(np.float32)
    level = 6
    sphere = S.equirect_to_sphere(img, level)
    err = np.abs(sphere - _smooth_field(mesh.face_centers(level)))
    assert err.max() < 2e-3  # including faces at the seam and over the poles


def test_roundtrip_keeps_a_smooth_image_and_is_continuous_across_the_seam():
    h, w = 128, 256
    img = _smooth_field(S.pixel_directions(h, w)).astype(np.float32)
    sphere = S.equirect_to_sphere(img, 7)
    for mode, tol in (("nearest", 0.03), ("smooth", 0.01)):
        back = S.sphere_to_equirect(sphere, h, w, mode=mode)
        assert back.shape == img.shape
        assert np.abs(back - img).max() < tol, mode
        seam_jump = np.abs(back[:, 0] - back[:, -1]).max()
        inner_jump = np.abs(np.diff(back, axis=1)).max()
        assert seam_jump <= inner_jump + 1e-6, (
            mode
        )  # the seam is no worse than any other column pair


def test_sphere_to_equirect_nearest_takes_the_containing_face():
    level = 4
    values = np.arange(mesh.num_faces(level))
    img = S.sphere_to_equirect(values, H, W)
    assert img.dtype == values.dtype and img.shape == (H, W)
    np.testing.assert_array_equal(
        img.reshape(-1), S.locate(S.pixel_directions(H, W).reshape(-1, 3), level)
    )
    assert S.contains(S.pixel_directions(H, W).reshape(-1, 3), img.reshape(-1), level).all()


def test_smooth_keeps_constants_and_is_a_convex_combination():
    level = 3
    const = np.full((mesh.num_faces(level), 2), 3.25)
    np.testing.assert_allclose(S.sphere_to_equirect(const, H, W, mode="smooth"), 3.25, rtol=1e-6)
    rnd = np.random.default_rng(0).random(mesh.num_faces(level))
    out = S.sphere_to_equirect(rnd, H, W, mode="smooth")
    assert out.min() >= rnd.min() - 1e-6 and out.max() <= rnd.max() + 1e-6


def test_constant_panorama_stays_constant_on_the_sphere():
    for dtype in (np.uint8, np.uint16, np.float32, np.float64):
        img = np.full((H, W, 3), 7, dtype)
        for mode in ("bilinear", "nearest"):
            out = S.equirect_to_sphere(img, 4, mode=mode)
            assert out.dtype == np.float32 and out.shape == (mesh.num_faces(4), 3)
            np.testing.assert_array_equal(out, 7)


def test_more_than_four_channels_and_2d_images():
    img = np.random.default_rng(0).random((H, W, 7)).astype(np.float32)
    out = S.equirect_to_sphere(img, 3)
    for c in range(7):
        np.testing.assert_allclose(out[:, c], S.equirect_to_sphere(img[..., c], 3), atol=1e-6)
    assert S.equirect_to_sphere(img[..., 0], 3).shape == (mesh.num_faces(3),)


def test_triangle_resolution_is_a_reshape_of_the_finer_level():
    img = np.random.default_rng(0).random((H, W, 3)).astype(np.float32)
    mr, tr = 3, 2
    packed = S.equirect_to_sphere(img, mr, tr=tr, labelling="native")
    fine = S.equirect_to_sphere(img, mr + tr)
    assert packed.shape == (mesh.num_faces(mr), 3 * 4**tr)
    f, s, c = 17, 5, 2  # feature s * C + c of face f is channel c of descendant f * 4**tr + s
    assert packed[f, s * 3 + c] == fine[f * 4**tr + s, c]
    np.testing.assert_array_equal(S.unpack_subfaces(packed, tr, "native"), fine)
    np.testing.assert_array_equal(S.pack_subfaces(fine, tr, "native"), packed)
    # the 4**tr sub-samples of a face lie inside it
    centers = mesh.face_centers(mr + tr)
    assert S.contains(centers, np.arange(len(centers)) // 4**tr, mr).all()


def test_resolution_table():
    for (h, w), sr in S.RESOLUTION_TABLE.items():
        assert S.spherical_resolution(h, w) == sr
        assert S.image_resolution(sr) == (h, w)
    assert S.spherical_resolution(500, 1000) == 8


def test_maps_are_cached():
    img = np.zeros((H, W, 3), np.uint8)
    S.equirect_to_sphere(img, 4)
    assert S._bilinear_maps(4, H, W) is S._bilinear_maps(4, H, W)
    assert S.pixel_faces(4, H, W) is S.pixel_faces(4, H, W)


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((H, W + 2, 3), np.uint8), "width == 2 \\* height"),
        (np.zeros((H,), np.uint8), r"shape \[H, W\] or \[H, W, C\]"),
        (np.zeros((H, W, 3, 1), np.uint8), r"shape \[H, W\] or \[H, W, C\]"),
        (np.zeros((H, W), np.int64), "dtype must be one of uint8, uint16, float32, float64"),
        (np.zeros((H, W), bool), "dtype must be one of"),
        (np.full((H, W), np.nan, np.float32), "image contains 8192 NaN or infinite values"),
        ([[0.0]], "image must be a numpy array"),
    ],
)
def test_equirect_to_sphere_bad_image(image, match):
    with pytest.raises((ValueError, TypeError), match=match):
        S.equirect_to_sphere(image, 3)


def test_bad_arguments():
    img = np.zeros((H, W), np.float32)
    with pytest.raises(ValueError, match="level must be an integer in 0..9"):
        S.equirect_to_sphere(img, 10)
    with pytest.raises(ValueError, match="tr must be an integer in 0..1"):
        S.equirect_to_sphere(img, 8, tr=2)
    with pytest.raises(ValueError, match="mode must be 'bilinear' or 'nearest'"):
        S.equirect_to_sphere(img, 2, mode="cubic")
    with pytest.raises(ValueError, match="values must have 20 \\* 4\\*\\*level rows"):
        S.sphere_to_equirect(np.zeros(100), H, W)
    with pytest.raises(ValueError, match="width == 2 \\* height"):
        S.sphere_to_equirect(np.zeros(80), 10, 30)
    with pytest.raises(ValueError, match="mode must be 'nearest' or 'smooth'"):
        S.sphere_to_equirect(np.zeros(80), H, W, mode="bilinear")
    with pytest.raises(ValueError, match=r"directions must have shape \[\.\.\., 3\]"):
        S.locate(np.zeros((4, 2)), 1)
    with pytest.raises(ValueError, match="directions must be non-zero"):
        S.locate(np.zeros((4, 3)), 1)
    with pytest.raises(ValueError, match="not a multiple of 4\\*\\*tr"):
        S.unpack_subfaces(np.zeros((80, 6)), 1)


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
def test_packing_follows_the_labelling_and_round_trips(labelling):
    rng = np.random.default_rng(1)
    mr, tr = 2, 2
    fine = rng.random((mesh.num_faces(mr + tr), 3)).astype(np.float32)
    order = mesh.subface_order(mr, tr, labelling)
    packed = S.pack_subfaces(fine, tr, labelling)
    np.testing.assert_array_equal(packed, fine[order].reshape(mesh.num_faces(mr), -1))
    np.testing.assert_array_equal(S.unpack_subfaces(packed, tr, labelling), fine)
    t = torch.from_numpy(fine).unsqueeze(0).repeat(2, 1, 1)  # torch and leading dims alike
    torch.testing.assert_close(S.pack_subfaces(t, tr, labelling)[1], torch.from_numpy(packed))
    torch.testing.assert_close(
        S.unpack_subfaces(S.pack_subfaces(t, tr, labelling), tr, labelling), t
    )
    img = rng.random((H, W, 3)).astype(np.float32)
    np.testing.assert_array_equal(
        S.equirect_to_sphere(img, mr, tr=tr, labelling=labelling),
        S.pack_subfaces(S.equirect_to_sphere(img, mr + tr), tr, labelling),
    )
    with pytest.raises(ValueError, match="labelling must be one of"):
        S.pack_subfaces(fine, tr, "spiral")


def test_sample_pixels_reads_pixel_centres_exactly_and_composes_sample_directions():
    rng = np.random.default_rng(3)
    image = rng.uniform(0, 10, (8, 16, 3)).astype(np.float32)
    rows, cols = np.meshgrid(np.arange(8), np.arange(16), indexing="ij")
    u, v = cols.ravel() + 0.5, rows.ravel() + 0.5  # every pixel's centre
    for mode in ("bilinear", "nearest"):
        np.testing.assert_array_equal(S.sample_pixels(image, u, v, mode), image.reshape(-1, 3))
        np.testing.assert_array_equal(
            S.sample_pixels(image[..., 0], u, v, mode), image[..., 0].ravel()
        )
    # between two centres bilinear takes the mean; across the seam it wraps
    half = S.sample_pixels(image, np.array([1.0, 16.0]), np.array([0.5, 0.5]))
    np.testing.assert_allclose(half[0], (image[0, 0] + image[0, 1]) / 2, rtol=1e-6)
    np.testing.assert_allclose(half[1], (image[0, 15] + image[0, 0]) / 2, rtol=1e-6)
    # sample_directions is the projection, then sample_pixels
    d = rng.normal(size=(5, 7, 3))
    pu, pv = S.direction_to_pixel(d.reshape(-1, 3), 8, 16)
    for mode in ("bilinear", "nearest"):
        want = S.sample_pixels(image, pu, pv, mode).reshape(5, 7, 3)
        np.testing.assert_array_equal(S.sample_directions(image, d, mode), want)
    with pytest.raises(ValueError, match="u and v must be"):
        S.sample_pixels(image, u, v[:-1])
