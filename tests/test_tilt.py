"""Tilted cameras: the rotation is exact (angle, horizontal axis, the fixed pitch and roll), a
level panorama turned and turned back comes back within resampling error, and the evaluation
CLI tilts seeded, identically for every model of a seed."""

import json

import numpy as np
import pytest

from sphgnn import sampling
from sphgnn.cli import evaluate as evaluate_cli
from sphgnn.data.synthetic import random_scene, render
from sphgnn.data.transforms import Tilt, camera_tilt, rotate

UP = np.array([0.0, 0.0, -1.0])  # sphgnn.sampling: +z points down


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(a @ b, -1, 1)))


@pytest.mark.parametrize("degrees", [10.0, 20.0, -7.5])
def test_random_tilt_turns_up_by_exactly_the_angle_about_a_horizontal_axis(degrees):
    tilt = Tilt(degrees)
    axes = []
    for seed in range(5):
        r = tilt.rotation(np.random.default_rng(seed))
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        assert _angle(r @ UP, UP) == pytest.approx(abs(degrees), abs=1e-9)
        w, v = np.linalg.eig(r)
        axis = np.real(v[:, np.argmin(np.abs(w - 1))])
        assert abs(axis[2]) < 1e-9  # the axis is horizontal
        axes.append(axis)
    # the azimuth is drawn: not the same axis for every image
    assert max(abs(axes[0] @ a) for a in axes[1:]) < 0.999
    assert np.allclose(
        Tilt(degrees).rotation(np.random.default_rng(3)), tilt.rotation(np.random.default_rng(3))
    )


def test_pitch_and_roll_turn_about_their_axes():
    forward, right = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    pitch = camera_tilt(pitch=15)
    np.testing.assert_allclose(pitch @ right, right, atol=1e-12)  # about +y
    assert _angle(pitch @ forward, forward) == pytest.approx(15)
    roll = camera_tilt(roll=-9)
    np.testing.assert_allclose(roll @ forward, forward, atol=1e-12)  # about +x
    assert _angle(roll @ UP, UP) == pytest.approx(9)
    np.testing.assert_allclose(
        Tilt(0, pitch=15, roll=-9).rotation(None), camera_tilt(15, -9), atol=1e-12
    )
    with pytest.raises(ValueError, match="pitch"):
        Tilt(pitch=float("nan"))


def test_a_level_panorama_turned_and_turned_back_matches_within_resampling_error():
    scene = random_scene(np.random.default_rng(0))
    rgb, depth = render(scene, 128, 256)
    r = Tilt(20).rotation(np.random.default_rng(1))
    there = rotate(rgb, depth, r)
    back_rgb, back_depth = rotate(*there, r.T)
    assert not np.array_equal(there[1], depth)
    rows = slice(8, -8)  # the poles resample the most
    colour = np.abs(back_rgb.astype(float) - rgb.astype(float))[rows]
    assert colour.mean() < 4.0  # two bilinear resamplings of 8-bit colour
    d = np.abs(back_depth - depth)[rows]
    # depth is taken from the nearest pixel twice: most pixels come back exactly, the rest lie
    # on depth edges
    assert np.mean(d == 0) > 0.8 and np.median(d) == 0
    # the turned panorama shows the scene seen along r @ direction
    dirs = sampling.pixel_directions(128, 256)[64, 10]
    assert there[1][64, 10] == pytest.approx(
        sampling.sample_directions(depth, (r @ dirs)[None], "nearest")[0]
    )


@pytest.mark.slow
def test_evaluate_tilt_is_seeded_and_recorded(checkpoint, tmp_path, capsys):
    outs = {}
    for name, args in (
        ("level", []),
        ("tilt", ["--tilt", "15"]),
        ("again", ["--tilt", "15"]),
        ("pitch", ["--pitch", "10", "--roll", "5"]),
    ):
        assert (
            evaluate_cli.main(
                ["--checkpoint", str(checkpoint), "--out", str(tmp_path / name), *args]
            )
            == 0
        )
        outs[name] = json.loads((tmp_path / name / "metrics.json").read_text())
    mre = {k: next(iter(v["methods"].values()))["equirect"]["MRE"] for k, v in outs.items()}
    assert mre["tilt"] == mre["again"]  # the same axes every time
    assert mre["tilt"] != mre["level"] and mre["pitch"] not in (mre["level"], mre["tilt"])
    assert outs["pitch"]["tilt"] == {"degrees": 0.0, "pitch": 10.0, "roll": 5.0}
    assert evaluate_cli.main(["--checkpoint", str(checkpoint), "--tilt", "400"]) == 2
    assert "tilt degrees" in capsys.readouterr().err
