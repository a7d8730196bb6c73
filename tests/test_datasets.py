"""Loaders for Stanford2D3D, Matterport3D and 3D60 on tiny trees in each dataset's on-disk
format."""

import os

import cv2
import numpy as np
import pytest
import torch

from sphgnn.data import Matterport3D, Stanford2D3D, ThreeD60, ToSphere, read_split_file

H, W = 16, 32
CAM = "camera_0a1b2c3d4e5f46a7b8c9d0e1f2a3b4c5_office_{k}_frame_equirectangular_domain_{kind}.png"


def _rgb(seed):
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def _write(path, image):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def stanford_tree(root, areas=("area_1", "area_5a")):
    for n, area in enumerate(areas):
        pano = root / area / "pano"
        depth = np.full((H, W), 1024, np.uint16)  # 2 m
        depth[:3] = 65535  # invalid
        _write(pano / "rgb" / CAM.format(k=n, kind="rgb"), _rgb(n)[..., ::-1])
        _write(pano / "depth" / CAM.format(k=n, kind="depth"), depth)
    return root


def test_stanford_official_fold_by_area(tmp_path):
    root = stanford_tree(tmp_path)
    train = Stanford2D3D(root, "train", height=H, width=W)
    test = Stanford2D3D(root, "test", height=H, width=W)
    assert (
        len(train) == len(test) == 1 and "office_0" in train.name(0) and "office_1" in test.name(0)
    )
    assert (
        len(Stanford2D3D(root, "val", height=H, width=W, to_sphere=None)) == 0
    )  # 1 of 20 held out
    s = train[0]
    np.testing.assert_array_equal(s["rgb"].numpy(), _rgb(0))
    gt = s["gt"].numpy()
    assert np.all(gt[:3] == 0) and np.all(gt[3:] == 2.0)  # metres = value / 512; 65535 -> 0
    assert Stanford2D3D.max_depth == 16.0


def test_stanford_resizes_to_512x1024_by_default(tmp_path):
    root = stanford_tree(tmp_path, areas=("area_2",))
    s = Stanford2D3D(root, "train")[0]
    assert s["rgb"].shape == (512, 1024, 3) and s["gt"].shape == (512, 1024)
    assert set(np.unique(s["gt"].numpy())) == {
        0.0,
        2.0,
    }  # nearest: no value invented between 0 and 2


def test_stanford_with_a_unifuse_list(tmp_path):
    root = tmp_path
    rgb = root / "area_5a" / "rgb_" / CAM.format(k=3, kind="rgb")
    depth = root / "area_5a" / "depth" / CAM.format(k=3, kind="depth")
    _write(rgb, _rgb(3)[..., ::-1])
    _write(depth, np.full((H, W), 512 * 3, np.uint16))
    split = root / "stanford2d3d_test.txt"
    split.write_text(
        f"{rgb.relative_to(root)} {depth.relative_to(root)}"
    )  # last line without newline
    ds = Stanford2D3D(root, split_file=split, height=H, width=W)
    assert len(ds) == 1 and np.all(ds[0]["gt"].numpy() == 3.0)


def matterport_tree(root, n=2):
    lines = []
    for i in range(n):
        pano = f"{i:032x}"
        rgb = root / "17DRP5sb8fy" / "pano_skybox_color" / f"{pano}.jpg"
        depth = root / "17DRP5sb8fy" / "pano_depth" / f"{pano}.png"
        _write(rgb, _rgb(i))
        d = np.full((H, W), 4000 * (i + 1), np.uint16)
        d[-2:] = 0  # the bottom band has no depth
        _write(depth, d)
        lines.append(f"{rgb.relative_to(root)} {depth.relative_to(root)}")
    split = root / "matterport3d_test.txt"
    split.write_text("\n".join(lines) + "\n")
    return split


def test_matterport_scale_and_invalid(tmp_path):
    ds = Matterport3D(tmp_path, matterport_tree(tmp_path), height=H, width=W)
    assert len(ds) == 2
    for i in range(2):
        gt = ds[i]["gt"].numpy()
        assert np.all(gt[-2:] == 0) and np.all(gt[:-2] == i + 1.0)  # metres = value / 4000


def threed60_tree(root):
    base = root / "Matterport3D"
    ramp = np.tile(np.linspace(1, 5, W, dtype=np.float32), (H, 1))
    ramp[0, :4] = np.inf
    ramp[1, :4] = np.nan
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = np.arange(W, dtype=np.uint8)[None] * 8  # colour encodes the column, like depth
    _write(base / "86_fa5f164b48f043c6b2b0bb9e8631a4821_color_0_Left_Down_0.0.png", rgb[..., ::-1])
    _write(base / "86_fa5f164b48f043c6b2b0bb9e8631a4821_depth_0_Left_Down_0.0.exr", ramp)
    split = root / "3d60_test.txt"
    split.write_text(
        "Matterport3D/86_fa5f164b48f043c6b2b0bb9e8631a4821_color_0_Left_Down_0.0.png "
        "Matterport3D/86_fa5f164b48f043c6b2b0bb9e8631a4821_depth_0_Left_Down_0.0.exr\n"
        "Matterport3D/86_fa5f164b48f043c6b2b0bb9e8631a4821_color_0_Left_Down_90.0.png "
        "Matterport3D/86_fa5f164b48f043c6b2b0bb9e8631a4821_depth_0_Left_Down_90.0.exr\n"
    )
    return split, rgb, ramp


def test_3d60_exr_invalid_markers_and_rotation_suffix(tmp_path):
    assert os.environ.get("OPENCV_IO_ENABLE_OPENEXR") == "1"  # set by importing sphgnn
    split, rgb, ramp = threed60_tree(tmp_path)
    ds = ThreeD60(tmp_path, split, height=H, width=W)
    assert ThreeD60.max_depth == 10.0
    s0, s90 = ds[0], ds[1]
    expect = np.where(
        np.isfinite(ramp), ramp, 0
    )  # inf and NaN are 3D60's invalid markers (no warning)
    np.testing.assert_allclose(s0["gt"].numpy(), expect)
    np.testing.assert_allclose(
        s90["gt"].numpy(), np.roll(expect, W // 4, axis=1)
    )  # 90 degrees = W / 4
    np.testing.assert_array_equal(
        s90["rgb"].numpy(), np.roll(rgb, W // 4, axis=1)
    )  # colour stays aligned


def test_sample_type_is_shared_and_loads_with_two_workers(tmp_path):
    to_sphere = ToSphere(2, 1, stages=(0, 1), max_depth=16)
    datasets = [
        Matterport3D(
            tmp_path, matterport_tree(tmp_path, 4), height=H, width=W, to_sphere=to_sphere
        ),
        Stanford2D3D(
            stanford_tree(tmp_path / "s2d3d"), "train", height=H, width=W, to_sphere=to_sphere
        ),
    ]
    keys = {frozenset(ds[0]) for ds in datasets}
    assert keys == {frozenset({"x", "depth", "mask", "gt", "rgb", "name"})}
    batches = list(torch.utils.data.DataLoader(datasets[0], batch_size=2, num_workers=2))
    assert len(batches) == 2 and batches[0]["x"].shape == (2, 320, 12)
    assert batches[1]["depth"][1].shape == (2, 80, 4)


# --------------------------------------------------------------------------- bad input


def test_missing_file_names_the_path_and_the_split_line(tmp_path):
    split = matterport_tree(tmp_path)
    lines = split.read_text().splitlines()
    gone = tmp_path / lines[1].split()[1]
    gone.unlink()
    ds = Matterport3D(tmp_path, split, height=H, width=W)
    with pytest.raises(FileNotFoundError, match=f"{gone.name} not found .*matterport3d_test.txt:2"):
        ds[1]


def test_truncated_images_are_refused_naming_the_file(tmp_path):
    split = matterport_tree(tmp_path)
    rgb, depth = (tmp_path / f for f in split.read_text().splitlines()[0].split())
    depth.write_bytes(depth.read_bytes()[:-30])  # decodable: OpenCV would fill the rows
    with pytest.raises(ValueError, match=f"depth image .*{depth.name} .*listed at .* is truncated"):
        Matterport3D(tmp_path, split, height=H, width=W)[0]
    depth.write_bytes(b"")
    with pytest.raises(ValueError, match=f"cannot read depth image .*{depth.name}"):
        Matterport3D(tmp_path, split, height=H, width=W)[0]
    rgb.write_bytes(rgb.read_bytes()[:-30])  # the colour image gets predict's checks
    with pytest.raises(ValueError, match=f"colour image .*{rgb.name} is truncated .*listed at"):
        Matterport3D(tmp_path, split, height=H, width=W)[0]


def test_depth_size_must_match_colour(tmp_path):
    split = matterport_tree(tmp_path)
    depth = tmp_path / split.read_text().splitlines()[0].split()[1]
    _write(depth, np.ones((H // 2, W // 2), np.uint16))
    with pytest.raises(ValueError, match="depth is 8x16 but colour is 16x32"):
        Matterport3D(tmp_path, split, height=H, width=W)[0]


def test_nan_depth_is_masked_with_a_warning_count(tmp_path):
    split = matterport_tree(tmp_path)
    ds = Matterport3D(tmp_path, split, height=H, width=W)
    original = ds.read

    def with_nan(i):
        rgb, depth = original(i)
        depth[0, :5] = np.nan
        return rgb, depth

    ds.read = with_nan
    with pytest.warns(RuntimeWarning, match="5 NaN or infinite depth values masked"):
        gt = ds[0]["gt"].numpy()
    assert np.all(gt[0, :5] == 0) and np.isfinite(gt).all()


def test_malformed_split_line_names_its_number(tmp_path):
    split = tmp_path / "list.txt"
    split.write_text("a.png b.png\n\n# comment\nonly_one_path.png\n")
    with pytest.raises(ValueError, match=r"list.txt:4: expected '<rgb path> <depth path>'"):
        read_split_file(split, tmp_path)
    with pytest.raises(FileNotFoundError, match="split file .*nope.txt not found"):
        read_split_file(tmp_path / "nope.txt", tmp_path)


def test_not_a_panorama(tmp_path):
    split = matterport_tree(tmp_path)
    rgb, depth = (tmp_path / p for p in split.read_text().splitlines()[0].split())
    _write(rgb, np.zeros((H, H, 3), np.uint8))
    _write(depth, np.ones((H, H), np.uint16))
    with pytest.raises(ValueError, match="16x16 is not an equirectangular panorama"):
        Matterport3D(tmp_path, split, height=H, width=W)[0]


def test_empty_stanford_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="no Stanford2D3D panoramas .*area_5a"):
        Stanford2D3D(tmp_path, "test")


def test_stanford_validation_is_held_out_of_the_training_areas_not_the_test_fold(tmp_path):
    for k in range(40):  # 40 training-area panoramas, 2 test-area ones
        area = "area_1" if k < 40 else "area_5a"
        _write(
            tmp_path
            / area
            / "pano"
            / "rgb"
            / f"camera_{k:02d}_office_{k}_frame_equirectangular_domain_rgb.png",
            _rgb(0)[..., ::-1],
        )
    for k in range(2):
        _write(
            tmp_path
            / "area_5a"
            / "pano"
            / "rgb"
            / f"camera_t{k}_office_{k}_frame_equirectangular_domain_rgb.png",
            _rgb(0)[..., ::-1],
        )
    names = {
        s: {e.rgb.name for e in Stanford2D3D(tmp_path, s, height=H, width=W).entries}
        for s in ("train", "val", "test")
    }
    assert (len(names["train"]), len(names["val"]), len(names["test"])) == (38, 2, 2)
    assert not names["val"] & names["train"] and not names["val"] & names["test"]
    assert all("area" not in n and "camera_t" not in n for n in names["val"])


@pytest.mark.parametrize("listed", ["../outside.png", "/etc/passwd", "a/../../x.png"])
def test_split_list_paths_must_stay_inside_the_root(tmp_path, listed):
    split = tmp_path / "list.txt"
    split.write_text(f"ok.png {listed}\n")
    with pytest.raises(ValueError, match=r"list.txt:1: .* is not a path inside the dataset root"):
        read_split_file(split, tmp_path)


def test_check_finds_every_missing_file_before_training(tmp_path):
    split = matterport_tree(tmp_path, 4)
    ds = Matterport3D(tmp_path, split, height=H, width=W)
    ds.check()  # all there, valid depth
    for line in split.read_text().splitlines()[1:3]:
        (tmp_path / line.split()[0]).unlink()
    with pytest.raises(
        FileNotFoundError,
        match=r"2 listed file\(s\) of Matterport3D not found: .*txt:2\); .*txt:3\)",
    ):
        ds.check()


def test_check_refuses_depth_without_a_valid_pixel_and_8_bit_depth(tmp_path):
    split = matterport_tree(tmp_path, 2)
    depth = tmp_path / split.read_text().splitlines()[1].split()[1]
    _write(depth, np.zeros((H, W), np.uint16))  # all invalid
    ds = Matterport3D(tmp_path, split, height=H, width=W)
    with pytest.raises(ValueError, match=r"no depth in \(0.1, 16\] m \(all zero\)"):
        ds.check()
    _write(depth, np.full((H, W), 4000 * 15, np.uint16))  # 15 m everywhere, beyond 10 m
    with pytest.raises(ValueError, match=r"no depth in \(0.1, 10\] m \(median 15 m\)"):
        ds.check(max_depth=10)
    _write(depth, np.full((H, W), 200, np.uint8))  # a picture of depth, not depth
    with pytest.raises(ValueError, match="is 8-bit"):
        ds.check()


def test_a_scene_folder_may_be_a_link_and_a_bom_is_not_part_of_a_path(tmp_path):
    elsewhere = tmp_path / "other_disk"
    split = matterport_tree(elsewhere)
    root = tmp_path / "root"
    root.mkdir()
    os.symlink(elsewhere / "17DRP5sb8fy", root / "17DRP5sb8fy")  # a scene kept on another disk
    listed = root / "list.txt"
    listed.write_bytes(b"\xef\xbb\xbf" + split.read_bytes())  # saved by a Windows editor
    ds = Matterport3D(root, listed, height=H, width=W)
    assert len(ds) == 2 and np.all(ds[1]["gt"].numpy()[:-2] == 2.0)


def test_depth_in_another_unit_is_warned_naming_the_unit(tmp_path, caplog):
    split = matterport_tree(tmp_path, 2)  # medians 1 and 2 m: indoor
    with caplog.at_level("WARNING", logger="sphgnn.data.datasets"):
        Matterport3D(tmp_path, split, height=H, width=W).check(max_depth=16)
    assert not caplog.records
    for line in split.read_text().splitlines():  # millimetres where quarter millimetres belong
        depth = tmp_path / line.split()[1]
        raw = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)
        _write(depth, (raw // 4).astype(np.uint16))
    with caplog.at_level("WARNING", logger="sphgnn.data.datasets"):
        Matterport3D(tmp_path, split, height=H, width=W).check(max_depth=16)
    (record,) = caplog.records
    assert "median depth of 2 panoramas is 0.375 m" in record.getMessage()
    assert "metres = stored value / 4000" in record.getMessage()


def test_splits_that_share_panoramas_are_warned_once(tmp_path, caplog):
    from sphgnn.data.datasets import warn_shared

    split = matterport_tree(tmp_path, 3)
    lines = split.read_text().splitlines()
    (tmp_path / "train.txt").write_text("\n".join(lines[:2]) + "\n")
    (tmp_path / "test.txt").write_text("\n".join(lines[1:]) + "\n")
    train, test = (
        Matterport3D(tmp_path, tmp_path / f, height=H, width=W) for f in ("train.txt", "test.txt")
    )
    with caplog.at_level("WARNING", logger="sphgnn.data.datasets"):
        shared = warn_shared(train, test, "test")
    assert shared == [tmp_path / lines[1].split()[0]]
    (record,) = caplog.records
    assert "1 panorama(s) of the test split are also in the training split" in record.getMessage()
    caplog.clear()
    (tmp_path / "test.txt").write_text(lines[2] + "\n")
    test = Matterport3D(tmp_path, tmp_path / "test.txt", height=H, width=W)
    assert warn_shared(train, test, "test") == [] and not caplog.records


def test_stanford_blank_bands_get_no_depth(tmp_path):
    from sphgnn.data.datasets import blank_bands

    root = tmp_path / "s2d3d"
    pano = root / "area_1" / "pano"
    rgb = _rgb(3)
    rgb[:2] = 0  # the blank bands Stanford2D3D's camera leaves at the top and bottom
    rgb[-3:] = 1  # near-black counts as blank
    assert blank_bands(rgb) == (2, 3)
    rgb_stray = rgb.copy()
    rgb_stray[-1, 5] = 200  # a row with a lit pixel in 32 (3%) is not blank
    assert blank_bands(rgb_stray) == (2, 0)
    _write(pano / "rgb" / CAM.format(k=0, kind="rgb"), rgb[..., ::-1])
    _write(pano / "depth" / CAM.format(k=0, kind="depth"), np.full((H, W), 1024, np.uint16))
    gt = Stanford2D3D(root, "train", height=H, width=W, to_sphere=None)[0]["gt"].numpy()
    assert (gt[:2] == 0).all() and (gt[-3:] == 0).all() and (gt[2:-3] == 2.0).all()
    kept = Stanford2D3D(root, "train", height=H, width=W, to_sphere=None, blank_bands_invalid=False)
    assert (kept[0]["gt"].numpy() == 2.0).all()


def test_prepare_stanford2d3d_lists_the_fold_and_reports_what_training_reads(tmp_path, capsys):
    from sphgnn.cli.prepare import main

    root = tmp_path / "s2d3d"
    for k in range(20):  # area_1: 19 training panoramas and the 20th held out for validation
        pano = root / "area_1" / "pano"
        _write(pano / "rgb" / CAM.format(k=k, kind="rgb"), _rgb(k)[..., ::-1])
        _write(pano / "depth" / CAM.format(k=k, kind="depth"), np.full((H, W), 1024, np.uint16))
    rgb = _rgb(99)
    rgb[:2] = 0  # a blank band at the top
    depth = np.full((H, W), 2048, np.uint16)  # 4 m
    depth[-1] = 65535  # invalid
    _write(root / "area_5a" / "pano" / "rgb" / CAM.format(k=99, kind="rgb"), rgb[..., ::-1])
    _write(root / "area_5a" / "pano" / "depth" / CAM.format(k=99, kind="depth"), depth)
    out = tmp_path / "lists"
    assert main(["stanford2d3d", "--root", str(root), "--out", str(out)]) == 0
    lines = {
        s: (out / f"stanford2d3d_{s}.txt").read_text().split("\n")[:-1]
        for s in ("train", "val", "test")
    }
    assert [len(lines[s]) for s in ("train", "val", "test")] == [19, 1, 1]
    for split in lines:  # the lists give the loader the same panoramas
        by_list = Stanford2D3D(root, split_file=out / f"stanford2d3d_{split}.txt", to_sphere=None)
        assert [e.rgb for e in by_list.entries] == [
            e.rgb for e in Stanford2D3D(root, split, to_sphere=None).entries
        ]
    assert "office_9_" in lines["val"][0]  # the 20th by path
    assert "area_5a/pano/depth/" in lines["test"][0]
    printed = capsys.readouterr().out.splitlines()
    test_line = next(line for line in printed if line.startswith("test "))
    # 2 blank rows and 1 invalid row of 16: 13/16 valid, all at 4 m
    assert "blank bands 2 + 0 rows, 81.2% valid, 4.00..4.00 m" in test_line, test_line
    assert printed[-1].startswith("21 panoramas of")
    assert main(["stanford2d3d", "--root", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["stanford2d3d", "--root", str(empty), "--out", str(out)]) == 2
    assert "no Stanford2D3D panoramas under" in capsys.readouterr().err
    assert (out / "stanford2d3d_test.txt").is_file()  # a failed run removes nothing
    test_depth = root / "area_5a" / "pano" / "depth" / CAM.format(k=99, kind="depth")
    test_depth.unlink()
    assert main(["stanford2d3d", "--root", str(root), "--out", str(out)]) == 2
    assert "1 file(s) missing, first: " in capsys.readouterr().err
    (root / "area_5a" / "pano" / "rgb" / CAM.format(k=99, kind="rgb")).unlink()
    assert main(["stanford2d3d", "--root", str(root), "--out", str(out)]) == 0  # no test areas
    assert not (out / "stanford2d3d_test.txt").exists()  # the earlier test list, removed
    said = capsys.readouterr()
    assert "removed" in said.out + said.err and (out / "stanford2d3d_train.txt").is_file()
    with pytest.raises(SystemExit) as stop:
        main(["stanford2d3d", "--root", str(root), "--out", str(out), "--height", "64"])
    assert stop.value.code == 2 and "are for matterport3d" in capsys.readouterr().err
