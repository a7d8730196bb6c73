"""The grid <-> sphere maps of the fusion model: bilinear taps, face means, pixel means, and the
layers that carry them (a constant stays constant, exact linear interpolation, the seam and the
poles wrap, the round trip of a smooth field)."""

import numpy as np
import pytest
import torch

from sphgnn import mesh, sampling
from sphgnn.nn.exchange import GridToSphere, SphereToGrid


def _directions_at(u, v, height, width):
    return sampling.pixel_to_direction(np.asarray(u), np.asarray(v), height, width)


def test_bilinear_taps_interpolate_a_linear_image_exactly():
    h, w = 16, 32
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    img = (0.3 * rows + 0.7 * cols + 2.0).reshape(-1)
    rng = np.random.default_rng(0)
    u, v = rng.uniform(1.0, w - 1.0, 200), rng.uniform(1.0, h - 1.0, 200)  # away from seam, poles
    index, weight = sampling.bilinear_taps(_directions_at(u, v, h, w), h, w)
    assert index.shape == weight.shape == (200, 4)
    np.testing.assert_allclose(weight.sum(1), 1.0, rtol=0, atol=1e-12)
    assert weight.min() >= 0
    expect = 0.3 * (v - 0.5) + 0.7 * (u - 0.5) + 2.0
    np.testing.assert_allclose((img[index] * weight).sum(1), expect, rtol=0, atol=1e-12)


def test_bilinear_taps_wrap_the_seam_and_cross_the_poles():
    h, w = 16, 32
    col = np.cos(2 * np.pi * (np.arange(w) + 0.5) / w)  # a function of longitude only
    img = np.tile(col, (h, 1)).reshape(-1)
    u = np.array([0.1, 0.3, w - 0.2, w - 0.45])  # between the last and the first column
    v = np.full(4, h / 2.0)
    index, weight = sampling.bilinear_taps(_directions_at(u, v, h, w), h, w)
    x = u - 0.5
    j0 = np.floor(x).astype(int)
    expect = (1 - (x - j0)) * col[j0 % w] + (x - j0) * col[(j0 + 1) % w]
    np.testing.assert_allclose((img[index] * weight).sum(1), expect, rtol=0, atol=1e-12)
    # above the first row's centre a tap crosses the north pole: row 0, longitude + pi
    index, weight = sampling.bilinear_taps(_directions_at([3.5], [0.25], h, w), h, w)
    rows, cols = np.divmod(index[0][weight[0] > 0], w)
    assert set(rows) == {0} and set(cols) == {3, 3 + w // 2}
    # and the whole rule is OpenCV's (equirect_to_sphere), up to its 1/32-pixel weight quantisation
    rand = np.random.default_rng(1).random((h, w, 3)).astype(np.float32)
    index, weight = sampling.bilinear_taps(mesh.face_centers(4), h, w)
    ours = (rand.reshape(-1, 3)[index] * weight[..., None]).sum(1)
    np.testing.assert_allclose(ours, sampling.equirect_to_sphere(rand, 4), atol=2 / 32)


@pytest.mark.parametrize("level, height", [(2, 16), (4, 16), (3, 32), (4, 64)])
def test_maps_are_averages_that_keep_a_constant(level, height):
    width = 2 * height
    index, weight = sampling.grid_to_sphere_taps(level, height, width)
    assert index.shape[0] == mesh.num_faces(level) and index.max() < height * width
    np.testing.assert_allclose(weight.sum(1), 1.0, rtol=0, atol=1e-12)
    # the descendants averaged are at least as many as the pixels (no aliasing of a fine grid)
    assert mesh.num_faces(level) * index.shape[1] // 4 >= height * width
    index, weight = sampling.sphere_to_grid_taps(level, height, width)
    assert index.shape[0] == height * width and index.max() < mesh.num_faces(level)
    np.testing.assert_allclose(weight.sum(1), 1.0, rtol=0, atol=1e-12)
    # every face feeds some pixel, also where the mesh is finer than the grid
    assert len(np.unique(index)) == mesh.num_faces(level)
    g2s, s2g = GridToSphere(level, height), SphereToGrid(level, height)
    c = torch.full((2, 3, height, width), 1.75)
    np.testing.assert_allclose(g2s(c).numpy(), 1.75, rtol=1e-6)
    out = s2g(torch.full((2, mesh.num_faces(level), 3), -0.5))
    np.testing.assert_allclose(out.numpy(), -0.5, rtol=1e-6)  # float32 sums of 1/K


def test_face_taps_are_the_mean_of_the_descendants_samples():
    index, weight = sampling.grid_to_sphere_taps(2, 32, 64, depth=1)
    fine_index, fine_weight = sampling.bilinear_taps(mesh.face_centers(3), 32, 64)
    img = np.random.default_rng(2).random(32 * 64)
    fine = (img[fine_index] * fine_weight).sum(1)
    np.testing.assert_allclose(
        (img[index] * weight).sum(1), fine.reshape(-1, 4).mean(1), rtol=0, atol=1e-12
    )


def test_pixel_taps_with_one_sample_are_the_face_of_the_centre():
    index, weight = sampling.sphere_to_grid_taps(3, 16, 32, samples=1)
    np.testing.assert_array_equal(index[:, 0], sampling.pixel_faces(3, 16, 32).reshape(-1))
    values = np.random.default_rng(3).random(mesh.num_faces(3))
    out = SphereToGrid(3, 16, samples=1)(torch.from_numpy(values)[None, :, None])[0, 0]
    np.testing.assert_allclose(out.numpy(), sampling.sphere_to_equirect(values, 16, 32))


def test_round_trip_of_a_smooth_field_stays_within_a_face():
    """grid -> sphere -> grid of f(d) = a . d (|grad f| <= 1): the error is below the size of a
    level-4 face (about 0.07 rad at 64 x 128), and it halves with each finer level."""
    a = np.array([0.6, -0.64, 0.48])  # unit
    errors = []
    for level, height in ((3, 32), (4, 64)):
        field = sampling.pixel_directions(height, 2 * height) @ a
        x = torch.from_numpy(field)[None, None]
        back = SphereToGrid(level, height)(GridToSphere(level, height)(x))[0, 0].numpy()
        errors.append(np.abs(back - field).max())
    assert errors[1] < 0.07 and errors[1] < 0.6 * errors[0]


def test_packed_input_map_is_equirect_to_sphere():
    rgb = np.random.default_rng(4).random((32, 64, 3)).astype(np.float32)
    layer = GridToSphere(3, 32, tr=1, labelling="north")
    ours = layer(torch.from_numpy(rgb).permute(2, 0, 1)[None])[0].numpy()
    ref = sampling.equirect_to_sphere(rgb, 3, "bilinear", tr=1, labelling="north")
    assert ours.shape == ref.shape == (mesh.num_faces(3), 12)
    np.testing.assert_allclose(ours, ref, atol=2 / 32)  # OpenCV's quantised weights


def test_layers_are_the_linear_maps_of_their_taps_and_differentiate_as_their_adjoints():
    g2s = GridToSphere(2, 8).double()
    s2g = SphereToGrid(2, 8).double()
    for layer, n_in, shape in ((g2s, 8 * 16, (1, 1, 8, 16)), (s2g, 320, (1, 320, 1))):
        dense = torch.zeros(layer.index.size(0), n_in, dtype=torch.float64)
        dense.scatter_add_(1, layer.index, layer.weight.double())
        x = torch.randn(shape, dtype=torch.float64, requires_grad=True)
        y = layer(x)
        np.testing.assert_allclose(
            y.reshape(-1).detach().numpy(), (dense @ x.reshape(-1)).detach().numpy(), atol=1e-12
        )
        g = torch.randn_like(y)
        (grad,) = torch.autograd.grad(y, x, g)
        np.testing.assert_allclose(
            grad.reshape(-1).numpy(), (dense.T @ g.reshape(-1)).numpy(), atol=1e-12
        )
    assert not dict(g2s.state_dict())  # tap tables are buffers that never enter a checkpoint


def test_layers_refuse_the_wrong_shape():
    with pytest.raises(ValueError, match=r"\[B, C, 16, 32\]"):
        GridToSphere(2, 16)(torch.zeros(1, 3, 8, 16))
    with pytest.raises(ValueError, match="320"):
        SphereToGrid(2, 16)(torch.zeros(1, 80, 3))
