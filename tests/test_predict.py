"""predict.py never loses or hides an output: names, overwrite, all-or-none, strict reading."""

import logging
import os
import struct
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from sphgnn import backend
from sphgnn._io import atomic_write_files
from sphgnn.cli.predict import expand, output_stems
from sphgnn.cli.predict import main as predict_main
from sphgnn.data import render_panorama
from sphgnn.images import read_rgb
from sphgnn.inference import MAP_HEIGHT, DepthPredictor, output_paths
from sphgnn.nn import kernels
from sphgnn.runtime import precision


def panorama(path, h=32, seed=0):
    rgb, _ = render_panorama(seed, 1, h, 2 * h)
    cv2.imwrite(str(path), rgb[..., ::-1])
    return rgb


def run(checkpoint, *args):
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "sphgnn.cli.predict",
            "--checkpoint",
            str(checkpoint),
            *map(str, args),
        ],
        capture_output=True,
        text=True,
    )


def test_colliding_names_keep_their_suffix_then_their_path(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    files = [
        tmp_path / "pano.jpg",
        tmp_path / "pano.png",
        tmp_path / "a" / "room.jpg",
        tmp_path / "b" / "room.jpg",
        tmp_path / "solo.jpg",
    ]
    assert output_stems(files) == ["pano_jpg", "pano_png", "a__room_jpg", "b__room_jpg", "solo"]
    for f in files:
        f.write_bytes(b"")
    named, _, _ = expand([str(files[-1]), str(files[-1]), str(files[0])])
    assert named == [files[-1], files[0]]  # a file named twice is predicted once


def test_every_input_gets_its_own_outputs_and_reruns_keep_them(checkpoint, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for i, p in enumerate(["pano.jpg", "pano.png", "a/room.jpg", "b/room.jpg"]):
        panorama(tmp_path / p, seed=i)
    out = tmp_path / "out"
    inputs = [tmp_path / "pano.jpg", tmp_path / "pano.png", tmp_path / "a", tmp_path / "b"]
    proc = run(checkpoint, *inputs, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "4 written, 0 skipped, 0 failed" in proc.stdout
    assert proc.stdout.count("uint16 millimetres") == 1  # the units, said once
    from sphgnn.images import png_text

    for depth in out.glob("*_depth.png"):  # and carried by every depth file
        assert png_text(depth.read_bytes()) == {"depth_unit": "mm", "depth_scale": "0.001"}
    stems = {p.name.removesuffix("_depth.png") for p in out.glob("*_depth.png")}
    assert stems == {"pano_jpg", "pano_png", "a__room_jpg", "b__room_jpg"}
    assert len(list(out.glob("*.ply"))) == 4 and len(list(out.glob("*_depth_color.png"))) == 4
    before = {p: p.read_bytes() for p in out.iterdir()}
    proc = run(checkpoint, *inputs, "--out", out)  # a rerun: nothing replaced, said so, exit 3
    assert proc.returncode == 3 and "0 written, 4 skipped, 0 failed" in proc.stdout
    assert "--overwrite" in proc.stderr
    assert {p: p.read_bytes() for p in out.iterdir()} == before
    proc = run(
        checkpoint, tmp_path / "pano.jpg", tmp_path / "pano.png", "--out", out, "--overwrite"
    )
    assert proc.returncode == 0 and "2 written" in proc.stdout


def test_bad_inputs_are_reported_one_by_one_and_the_good_ones_still_run(checkpoint, tmp_path):
    good = tmp_path / "good.jpg"
    panorama(good)
    data = good.read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 2])  # truncated JPEG
    ok, png = cv2.imencode(".png", np.zeros((16, 32, 3), np.uint8))
    (tmp_path / "cut.png").write_bytes(png.tobytes()[:-20])  # truncated PNG
    (tmp_path / "notes.jpg").write_text("not an image")
    cv2.imwrite(str(tmp_path / "square.png"), np.zeros((40, 40, 3), np.uint8))
    folder = tmp_path / "inputs"
    (folder / "x.jpg").mkdir(parents=True)  # a folder named like an image, inside an input folder
    proc = run(
        checkpoint,
        tmp_path / "cut.jpg",
        tmp_path / "cut.png",
        tmp_path / "notes.jpg",
        tmp_path / "square.png",
        tmp_path / "missing.jpg",
        folder,
        good,
        "--out",
        tmp_path / "o",
    )
    assert proc.returncode == 1
    err = proc.stderr
    assert "cut.jpg is truncated" in err and "cut.png is truncated" in err
    assert "notes.jpg is not a readable image" in err and "not an equirectangular panorama" in err
    assert "missing.jpg: not found" in err and "x.jpg: is a folder, not an image" in err
    assert "1 written, 0 skipped, 6 failed" in proc.stdout
    assert (tmp_path / "o" / "good_depth.png").is_file()
    assert not list((tmp_path / "o").glob("cut*")) and not list((tmp_path / "o").glob(".*.tmp"))


def test_too_large_inputs_are_refused_before_decoding(checkpoint, tmp_path):
    big = tmp_path / "big.png"
    # a PNG header claiming 40000 x 80000 pixels (3.2 gigapixels) and nothing else
    big.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + b"IHDR"
        + struct.pack(">IIBBBBB", 80000, 40000, 8, 2, 0, 0, 0)
        + b"\0" * 4
    )
    with pytest.raises(
        ValueError, match=r"big.png is 40000x80000 \(3200 megapixels\), above the limit"
    ):
        read_rgb(big)
    small = tmp_path / "small.jpg"
    panorama(small)
    proc = run(checkpoint, small, "--out", tmp_path / "o", "--max-megapixels", "0.001")
    assert proc.returncode == 1 and "above the limit of 0.001 megapixels" in proc.stderr


def test_exif_orientation_is_ignored(tmp_path):
    rgb = np.zeros((16, 32, 3), np.uint8)
    rgb[:4] = 255  # a bright top: a 180 degree turn would put it at the bottom
    ok, jpg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])
    jpg = jpg.tobytes()
    # APP1 Exif: little-endian TIFF, one IFD entry: Orientation (0x0112) = 3 (rotate 180)
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 1)
    tiff += struct.pack("<HHII", 0x0112, 3, 1, 3) + struct.pack("<I", 0)
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 6 + len(tiff)) + b"Exif\x00\x00" + tiff
    path = tmp_path / "tagged.jpg"
    path.write_bytes(jpg[:2] + app1 + jpg[2:])
    rotated = cv2.imread(str(path))  # OpenCV's default applies the tag ...
    assert rotated[:4].mean() < 50 and rotated[-4:].mean() > 200
    read = read_rgb(path)  # ... a panorama keeps its stored orientation
    assert read[:4].mean() > 200 and read[-4:].mean() < 50


def test_outputs_are_written_all_or_none(tmp_path):
    first = tmp_path / "keep.png"
    first.write_bytes(b"old")
    (tmp_path / "blocker").write_text("a file where a folder should be")
    with pytest.raises(OSError):
        atomic_write_files({first: b"new", tmp_path / "blocker" / "x.ply": b"data"})
    assert first.read_bytes() == b"old"  # untouched: the set failed before any rename
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker", "keep.png"]  # no temporaries


def test_a_write_failure_fails_that_input_only(checkpoint, tmp_path, monkeypatch, capsys):
    for name in ("a.jpg", "b.jpg"):
        panorama(tmp_path / name)
    import sphgnn.inference as inference

    real = inference.atomic_write_files

    def flaky(files):
        if any("a_depth" in str(p) for p in files):
            raise OSError(28, "No space left on device")
        return real(files)

    monkeypatch.setattr(inference, "atomic_write_files", flaky)
    code = predict_main(
        [
            str(tmp_path / "a.jpg"),
            str(tmp_path / "b.jpg"),
            "--checkpoint",
            str(checkpoint),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    captured = capsys.readouterr()
    assert code == 1 and "a.jpg: [Errno 28] No space left on device" in captured.err
    assert "1 written, 0 skipped, 1 failed" in captured.out
    assert not output_paths(tmp_path / "o", "a")["depth"].exists()
    assert all(p.exists() for p in output_paths(tmp_path / "o", "b").values())


def test_output_folder_must_be_a_folder(checkpoint, tmp_path):
    (tmp_path / "file").write_text("x")
    proc = run(checkpoint, tmp_path / "x.jpg", "--out", tmp_path / "file")
    assert proc.returncode == 2 and "--out" in proc.stderr and "not a folder" in proc.stderr


def test_large_inputs_interpolate_a_bounded_map(checkpoint, monkeypatch):
    predictor = DepthPredictor(checkpoint)
    sizes = []
    real = predictor.domain.equirect
    monkeypatch.setattr(
        predictor.domain, "equirect", lambda f, h, w: sizes.append((h, w)) or real(f, h, w)
    )
    rgb = np.zeros((2 * MAP_HEIGHT, 4 * MAP_HEIGHT, 3), np.uint8)
    depth = predictor.predict(rgb)
    assert depth.shape == rgb.shape[:2] and sizes == [(MAP_HEIGHT, 2 * MAP_HEIGHT)]


def test_every_output_is_resized_once_from_the_one_depth_map(checkpoint, tmp_path, monkeypatch):
    import trimesh

    import sphgnn.inference as inference

    for name, rows in (("MAP_HEIGHT", 8), ("CLOUD_HEIGHT", 8), ("PREVIEW_HEIGHT", 16)):
        monkeypatch.setattr(inference, name, rows)
    predictor = DepthPredictor(checkpoint)
    rgb = panorama(tmp_path / "pano.png", h=32)
    depth_map = predictor.depth_map(rgb)
    assert depth_map.shape == (8, 16)
    out = predictor.predict_file(tmp_path / "pano.png", tmp_path / "out")
    # the point cloud's grid is the map's own: its ranges are the map, not a map enlarged to the
    # input and shrunk back (which would interpolate between its pixels)
    ranges = np.linalg.norm(trimesh.load(out["ply"]).vertices, axis=1)
    np.testing.assert_allclose(ranges, depth_map.reshape(-1), rtol=1e-6)
    assert cv2.imread(str(out["preview"])).shape == (16, 32, 3)
    written = cv2.imread(str(out["depth"]), cv2.IMREAD_UNCHANGED)
    assert written.shape == (32, 64)
    np.testing.assert_array_equal(
        written, np.round(predictor.predict(rgb) * 1000).astype(np.uint16)
    )


@pytest.mark.parametrize("amx", [False, True])
def test_bf16_inference_multiplies_in_bfloat16_and_stays_close(checkpoint, amx):
    rgb, _ = render_panorama(5, 2, 32, 64)
    fp32, bf16 = DepthPredictor(checkpoint), DepthPredictor(checkpoint, precision="bf16")
    seen = []
    conv = bf16.forward.encoder[0][0].conv1.conv
    conv.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    with backend.switches(kernel_stencil_linear_amx=amx):
        a, b = fp32.predict(rgb), bf16.predict(rgb)
    # the bf16 product gives bf16 features; the AMX kernels (where the CPU has AMX) multiply in
    # bf16 and give fp32 ones (the products' rounding shows in the outputs' difference below)
    on_amx = amx and kernels.stencil_linear_amx_ops(conv.lin.weight) is not None
    assert seen and set(seen) == {torch.float32 if on_amx else torch.bfloat16}
    assert a.dtype == b.dtype == np.float32
    rel = np.abs(a - b) / a
    assert 0 < np.median(rel) < 0.02 and rel.max() < 0.1  # 8 mantissa bits: about 0.4% per product
    with pytest.raises(ValueError, match="precision must be one of"):
        DepthPredictor(checkpoint, precision="fp16")


def test_bf16_inference_without_native_units_is_said_once(checkpoint, monkeypatch, caplog):
    monkeypatch.setattr(precision, "native_bf16", lambda device: False)
    with caplog.at_level(logging.WARNING, logger=precision.log.name):
        DepthPredictor(checkpoint)
        DepthPredictor(checkpoint, precision="bf16")
    said = [r.getMessage() for r in caplog.records if r.name == precision.log.name]
    assert len(said) == 1 and said[0].startswith("--precision=bf16 on this CPU, which has no")


def test_files_that_break_a_reader_are_reported_and_the_folder_goes_on(checkpoint, tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "a_empty.jpg").write_bytes(b"")  # OpenCV raises on an empty buffer
    os.symlink(folder / "b_loop.jpg", folder / "b_loop.jpg")  # a link to itself
    panorama(folder / "c_good.jpg")
    proc = run(checkpoint, folder, "--out", tmp_path / "o")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "a_empty.jpg is empty (0 bytes)" in proc.stderr
    assert "b_loop.jpg is a broken symbolic link" in proc.stderr
    assert "1 written, 0 skipped, 2 failed" in proc.stdout
    assert (tmp_path / "o" / "c_good_depth.png").is_file()


def test_a_folder_predicted_into_itself_leaves_out_its_own_outputs(checkpoint, tmp_path):
    panorama(tmp_path / "pano.jpg")
    first = run(checkpoint, tmp_path, "--out", tmp_path)
    assert first.returncode == 0 and "1 written" in first.stdout
    again = run(checkpoint, tmp_path, "--out", tmp_path, "--overwrite")
    assert again.returncode == 0 and "1 written, 0 skipped, 0 failed" in again.stdout
    assert f"left out 2 files of {tmp_path}" in again.stderr
    assert not (tmp_path / "pano_depth_depth.png").exists()


def _with_gpano_xmp(jpeg: bytes, pitch: float, roll: float) -> bytes:
    """A JPEG with an APP1 XMP packet stating the camera's GPano pose, as 360 cameras write it."""
    packet = (
        '<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF><rdf:Description '
        'xmlns:GPano="http://ns.google.com/photos/1.0/panorama/" '
        f'GPano:ProjectionType="equirectangular" GPano:PosePitchDegrees="{pitch}" '
        f'GPano:PoseRollDegrees="{roll}"/></rdf:RDF></x:xmpmeta>'
    ).encode()
    body = b"http://ns.adobe.com/xap/1.0/\x00" + packet
    return jpeg[:2] + b"\xff\xe1" + (len(body) + 2).to_bytes(2, "big") + body + jpeg[2:]


def test_levelling_a_tilted_panorama_recovers_the_level_prediction(checkpoint, tmp_path):
    from sphgnn import sampling
    from sphgnn.data.transforms import Tilt
    from sphgnn.images import read_gpano_pose
    from sphgnn.metrics import depth_metrics

    predictor = DepthPredictor(checkpoint)
    level_rgb, level_gt = render_panorama(3, 2, 64, 128)
    pitch, roll = 20.0, -12.0
    tilted_rgb, tilted_gt = Tilt(pitch=pitch, roll=roll)(level_rgb, level_gt, None)
    d = predictor.domain
    # a model that knows where up is: it returns the level scene's depth whatever it sees
    oracle = sampling.pack_subfaces(
        sampling.equirect_to_sphere(level_gt, d.mr + d.tr, "nearest")[:, None], d.tr, d.labelling
    )
    predictor.forward = lambda x: [torch.from_numpy(oracle).float()[None]]
    level = depth_metrics(predictor.predict(level_rgb), level_gt, 16.0)["MRE"]
    blind = depth_metrics(predictor.predict(tilted_rgb), tilted_gt, 16.0)["MRE"]
    recovered = depth_metrics(predictor.predict(tilted_rgb, tilt=(pitch, roll)), tilted_gt, 16.0)[
        "MRE"
    ]
    assert level < 0.05 and blind > 0.15, (level, blind)
    assert recovered < level + 0.03, (level, blind, recovered)  # written in the input's frame
    # a model that reads each pixel's colour alone turns with the panorama: levelling it, then
    # turning its depth back, is the identity up to resampling
    predictor.forward = lambda x: [1.0 + 4.0 * x.unflatten(-1, (-1, 3)).mean(-1)]
    plain, levelled = (
        predictor.predict(tilted_rgb),
        predictor.predict(tilted_rgb, tilt=(pitch, roll)),
    )
    inside = np.abs(np.linspace(-90, 90, 64)) < 60  # the caps resample most
    assert np.abs(levelled - plain)[inside].mean() < 0.05 * plain[inside].mean()
    predictor = DepthPredictor(checkpoint)
    # the camera's own pose, from its XMP: predict --level gives the same depth
    jpeg = cv2.imencode(".jpg", tilted_rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 98])[1]
    (tmp_path / "tilted.jpg").write_bytes(_with_gpano_xmp(jpeg.tobytes(), pitch, roll))
    assert read_gpano_pose(tmp_path / "tilted.jpg") == (pitch, roll)
    proc = run(checkpoint, tmp_path / "tilted.jpg", "--out", tmp_path / "out", "--level")
    assert proc.returncode == 0, proc.stderr
    assert "levelled: pitch 20, roll -12" in proc.stdout
    by_flags = run(
        checkpoint,
        tmp_path / "tilted.jpg",
        "--out",
        tmp_path / "flags",
        "--pitch",
        "20",
        "--roll",
        "-12",
    )
    assert by_flags.returncode == 0 and "levelled: pitch 20, roll -12" in by_flags.stdout
    a = cv2.imread(str(tmp_path / "out" / "tilted_depth.png"), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(tmp_path / "flags" / "tilted_depth.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(a, b)
    plain = run(checkpoint, tmp_path / "tilted.jpg", "--out", tmp_path / "plain")
    assert "levelled" not in plain.stdout  # no --level: the XMP pose is not read
