"""Graph-level properties of the icosphere hierarchy (sphgnn.mesh)."""

import numpy as np
import pytest

from sphgnn import mesh

FAST_LEVELS = range(0, 7)


@pytest.mark.parametrize("level", FAST_LEVELS)
def test_counts_and_euler_characteristic(level):
    vertices, faces = mesh.icosphere(level)
    assert vertices.shape == (10 * 4**level + 2, 3) and vertices.dtype == np.float64
    assert faces.shape == (20 * 4**level, 3) and faces.dtype == np.int64
    edges = {tuple(sorted(e)) for f in faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    assert len(edges) == mesh.num_edges(level) == 30 * 4**level
    assert len(vertices) - len(edges) + len(faces) == 2
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1), 1.0, atol=1e-15)


@pytest.mark.slow
@pytest.mark.parametrize("level", [7, 8, 9])
def test_counts_fine_levels(level):
    vertices, faces = mesh.icosphere(level)
    assert vertices.shape == (mesh.num_vertices(level), 3)
    assert faces.shape == (mesh.num_faces(level), 3)
    assert len(mesh.get_level(level).edge_vertices) == mesh.num_edges(level)
    assert np.array_equal(np.bincount(faces.ravel()).clip(5, 6), np.bincount(faces.ravel()))
    nbr, rev = mesh.neighbours(level)
    assert np.array_equal(nbr[nbr, rev], np.repeat(np.arange(len(faces))[:, None], 3, axis=1))


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
@pytest.mark.parametrize("level", FAST_LEVELS)
def test_outward_winding(level, labelling):
    v, f = mesh.icosphere(level, labelling)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) > 0)


def test_level0_is_a_regular_icosahedron_symmetric_about_z():
    v, f = mesh.icosphere(0)
    assert np.allclose(v[0], [0, 0, 1]) and np.allclose(v[11], [0, 0, -1])
    d = v[f[:, [0, 1, 2]]] - v[f[:, [1, 2, 0]]]
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), np.sqrt(2 - 2 / np.sqrt(5)), atol=1e-12)
    a = 2 * np.pi / 5
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    turned = v @ rot.T
    assert all(np.min(np.linalg.norm(v - p, axis=1)) < 1e-12 for p in turned)


@pytest.mark.parametrize("level", range(0, 6))
def test_coarse_vertices_are_a_prefix_and_children_are_contiguous(level):
    vc, fc = mesh.icosphere(level, "native")
    vf, ff = mesh.icosphere(level + 1, "native")
    np.testing.assert_array_equal(vf[: len(vc)], vc)
    children = ff.reshape(-1, 4, 3)
    for j in range(3):  # corner child j keeps parent vertex j at position j
        np.testing.assert_array_equal(children[:, j, j], fc[:, j])
    mids = vf[children[:, 3]]  # the central child's corners are the parent's edge midpoints
    a, b, c = (vc[fc[:, k]] for k in range(3))
    for k, e in enumerate([a + b, b + c, c + a]):
        e = e / np.linalg.norm(e, axis=1, keepdims=True)
        np.testing.assert_allclose(mids[:, k], e, atol=1e-15)  # native central child (ab, bc, ca)


def _in_spherical_triangle(p, a, b, c, tol=1e-12):
    inside = [np.einsum("ij,ij->i", p, np.cross(x, y)) >= -tol for x, y in ((a, b), (b, c), (c, a))]
    return inside[0] & inside[1] & inside[2]


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_descendants_lie_inside_their_ancestor(depth):
    level = 2
    v, f = mesh.icosphere(level + depth)
    vc, fc = mesh.icosphere(level)
    ancestor = np.arange(len(f)) // 4**depth
    assert np.array_equal(ancestor.reshape(-1, 4**depth)[:, 0], np.arange(len(fc)))
    a, b, c = (vc[fc[ancestor, k]] for k in range(3))
    for k in range(3):  # every corner of every descendant is inside (or on) its ancestor
        assert _in_spherical_triangle(v[f[:, k]], a, b, c).all()
    assert _in_spherical_triangle(mesh.face_centers(level + depth), a, b, c, tol=0).all()
    np.testing.assert_allclose(
        mesh.face_areas(level + depth).reshape(-1, 4**depth).sum(1),
        mesh.face_areas(level),
        rtol=1e-12,
    )


@pytest.mark.parametrize("level", range(0, 7))
def test_areas_tile_the_sphere(level):
    np.testing.assert_allclose(mesh.face_areas(level).sum(), 4 * np.pi, rtol=1e-12)


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
@pytest.mark.parametrize("level", FAST_LEVELS)
def test_neighbours_are_three_distinct_edge_adjacent_faces_and_symmetric(level, labelling):
    _, faces = mesh.icosphere(level, labelling)
    nbr, rev = mesh.neighbours(level, labelling)
    f = np.arange(len(faces))
    assert nbr.shape == rev.shape == (len(faces), 3)
    assert np.all(nbr != f[:, None])
    assert np.all((nbr[:, 0] != nbr[:, 1]) & (nbr[:, 1] != nbr[:, 2]) & (nbr[:, 0] != nbr[:, 2]))
    # reverse slots: the neighbour across edge k sees f in slot rev[f, k],
    # across the same edge reversed
    assert np.array_equal(nbr[nbr, rev], np.broadcast_to(f[:, None], nbr.shape))
    g, j = nbr, rev
    for k in range(3):
        assert np.array_equal(faces[f, k], faces[g[:, k], (j[:, k] + 1) % 3])
        assert np.array_equal(faces[f, (k + 1) % 3], faces[g[:, k], j[:, k]])


def test_labellings_share_vertices_and_faces_up_to_rotation():
    level = 4
    vc, fc = mesh.icosphere(level, "canonical")
    vn, fn = mesh.icosphere(level, "native")
    np.testing.assert_array_equal(vc, vn)
    rot = mesh.canonical_rotation(level)
    np.testing.assert_array_equal(
        fc, np.take_along_axis(fn, (np.arange(3) + rot[:, None]) % 3, axis=1)
    )
    assert set(np.unique(rot)) == {0, 1, 2}
    np.testing.assert_array_equal(
        np.sort(mesh.neighbours(level, "canonical")[0], 1),
        np.sort(mesh.neighbours(level, "native")[0], 1),
    )


def _edge_alignment(level, labelling):
    """cos of the angle between edge k of each face and edge k of its base face (sign times
    orientation)."""
    v, f = mesh.icosphere(level, labelling)
    v0, f0 = mesh.icosphere(0, labelling)
    e = v[np.roll(f, -1, 1)] - v[f]
    e0 = (v0[np.roll(f0, -1, 1)] - v0[f0])[mesh.base_face(level)]
    e /= np.linalg.norm(e, axis=2, keepdims=True)
    e0 /= np.linalg.norm(e0, axis=2, keepdims=True)
    return np.einsum("fkd,fkd->fk", e, e0) * mesh.orientation(level, labelling)[:, None]


@pytest.mark.parametrize("level", range(1, 7))
def test_canonical_edges_parallel_to_base_edges(level):
    # defining property: edge k is parallel to the base face's edge k for upright faces and
    # anti-parallel for inverted ones (on the sphere: within 35 degrees at every level)
    assert _edge_alignment(level, "canonical").min() > np.cos(np.radians(35))
    # two orientation classes: per base face (4^l + 2^l) / 2 upright faces, the rest inverted
    o = mesh.orientation(level, "canonical")
    assert np.count_nonzero(o == 1) == 20 * (4**level + 2**level) // 2


@pytest.mark.parametrize("level", range(1, 7))
def test_canonical_slots_reciprocal_inside_base_faces_native_not(level):
    base = mesh.base_face(level)
    for labelling, expect in (("canonical", True), ("native", False)):
        nbr, rev = mesh.neighbours(level, labelling)
        same = base[nbr] == base[:, None]
        slot = np.broadcast_to(np.arange(3), nbr.shape)
        assert np.array_equal(rev[same], slot[same]) is expect
    assert _edge_alignment(level, "native").min() < 0  # native slot 0 turns around somewhere


def _slot0_directions(level, labelling):
    """Which base-face edge (and which sense) edge 0 of each face follows, as a set of (k, sign)."""
    v, f = mesh.icosphere(level, labelling)
    v0, f0 = mesh.icosphere(0, labelling)
    e = v[f[:, 1]] - v[f[:, 0]]
    e0 = (v0[np.roll(f0, -1, 1)] - v0[f0])[mesh.base_face(level)]  # base edges [F, 3, 3]
    cos = np.einsum(
        "fd,fkd->fk",
        e / np.linalg.norm(e, axis=1, keepdims=True),
        e0 / np.linalg.norm(e0, axis=2, keepdims=True),
    )
    k = np.abs(cos).argmax(1)
    return set(zip(k.tolist(), np.sign(cos[np.arange(len(k)), k]).astype(int).tolist()))


def test_native_slot0_points_in_six_directions_canonical_in_two():
    assert len(_slot0_directions(5, "native")) == 6
    assert _slot0_directions(5, "canonical") == {(0, 1), (0, -1)}


def test_cached_and_read_only():
    v, f = mesh.icosphere(3)
    assert mesh.icosphere(3)[0] is v
    with pytest.raises(ValueError):
        f[0, 0] = 1


@pytest.mark.parametrize("bad", [-1, 10, 2.5, "3", True, None])
def test_bad_level(bad):
    with pytest.raises((ValueError, TypeError), match="level must be an integer in 0..9"):
        mesh.icosphere(bad)


def test_bad_labelling():
    with pytest.raises(ValueError, match="labelling must be one of"):
        mesh.icosphere(2, "spiral")


# ----------------------------------------------------------------------------- north-aligned frames


@pytest.mark.parametrize("level", range(0, 7))
def test_north_frames_face_north_within_a_bound_the_others_do_not(level):
    # every face's up (frame_up, turned for inverted faces) is the closest of six candidates 60
    # degrees apart: within 30 degrees on flat triangles, 32.8 measured on the sphere (level 5)
    assert np.abs(mesh.north_deviation(level, "north")).max() < 35
    if level:
        for labelling in ("canonical", "native"):
            assert np.abs(mesh.north_deviation(level, labelling)).max() > 100


def test_north_labelling_rotates_native_faces_and_balances_the_classes():
    level = 4
    vn, fn = mesh.icosphere(level, "native")
    lv = mesh.get_level(level, "north")
    np.testing.assert_array_equal(
        lv.faces, np.take_along_axis(fn, (np.arange(3) + lv.rotation[:, None]) % 3, 1)
    )
    assert set(np.unique(lv.rotation)) == {0, 1, 2}
    o = mesh.orientation(level, "north")
    assert set(np.unique(o)) == {-1, 1} and abs(np.mean(o)) < 0.05
    # the canonical classes are relative to the base face: another partition
    assert not np.array_equal(o, mesh.orientation(level, "canonical"))


@pytest.mark.parametrize("level", [1, 3, 5])
def test_pole_rule_apex_at_the_north_pole_edge_on_top_at_the_south_pole(level):
    v, f = mesh.icosphere(level, "north")
    o = mesh.orientation(level, "north")
    for pole, cls in (
        (np.argmin(v[:, 2]), 1),
        (np.argmax(v[:, 2]), -1),
    ):  # up is -z: z = -1 is north
        around = np.nonzero((f == pole).any(axis=1))[0]
        assert len(around) == 5
        assert np.all(
            f[around, 2] == pole
        )  # vertex 2 is the pole: apex up in the north, down in the south
        assert np.all(o[around] == cls)


def test_local_north_is_the_tangent_of_up():
    c = mesh.face_centers(3)
    n = mesh.local_north(c)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", n, c), 0, atol=1e-12)
    assert np.all(n @ mesh.UP > 0)
    np.testing.assert_allclose(
        mesh.local_north(np.array([[0.0, 0.0, 1.0]])), [[1.0, 0.0, 0.0]]
    )  # pole rule


# ----------------------------------------------------------------------------- sub-face packing


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
@pytest.mark.parametrize("level, tr", [(0, 2), (3, 2), (4, 1), (2, 3)])
def test_packed_subfaces_sit_at_the_same_place_of_every_frame(level, tr, labelling):
    order = mesh.subface_order(level, tr, labelling)
    # a permutation inside each face's block of descendants
    np.testing.assert_array_equal(order // 4**tr, np.arange(mesh.num_faces(level)).repeat(4**tr))
    np.testing.assert_array_equal(np.sort(order), np.arange(len(order)))
    # measured: at most 11.3 degrees from the circular mean for every sample, face and labelling
    assert mesh.subface_spread(level, tr, labelling).max() < 15
    plain = mesh.subface_spread(level, tr, labelling, order=np.arange(len(order)))
    if labelling == "native":
        np.testing.assert_array_equal(order, np.arange(len(order)))  # a plain reshape
    elif level:
        assert plain.max() > 90  # the index order is not the frame order (measured 92-180 degrees)


@pytest.mark.parametrize("labelling", mesh.LABELLINGS)
def test_corner_sample_k_is_the_child_at_frame_vertex_k(labelling):
    level = 3
    faces = mesh.icosphere(level, labelling)[1]
    fine = mesh.icosphere(level + 1, "native")[1]
    order = mesh.subface_order(level, 1, labelling).reshape(-1, 4)
    for k in range(3):
        assert np.all((fine[order[:, k]] == faces[:, k : k + 1]).any(axis=1))
    assert np.all(order[:, 3] % 4 == 3)  # sample 3 is the central child
    if labelling == "canonical":  # and the canonical children carry the face's frame on
        np.testing.assert_array_equal(
            mesh.icosphere(level + 1, "canonical")[1][order[:, 0], 0], faces[:, 0]
        )
