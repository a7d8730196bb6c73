"""sphgnn-prepare on a Matterport3D tree the synthetic ray caster writes in the dataset's formats
(skybox faces, undistorted depth views, the camera file), against the panorama it renders
directly."""

import dataclasses

import cv2
import numpy as np
import pytest

from sphgnn.data.prepare import (
    PANORAMA_FROM_WORLD,
    SKYBOX_FACES,
    parse_camera_conf,
    skybox_to_equirect,
)
from sphgnn.data.synthetic import random_scene, render, render_rays

FACE = 96  # skybox face size
VIEW_H, VIEW_W, FOCAL = 80, 100, 82.0  # a depth view: about 63 x 52 degrees, as the rig's
PITCHES = (40.0, 0.0, -40.0)  # the rig's three cameras: up, level, down


def _face_directions(yaw, pitch, size):
    """World directions of a skybox face's pixels (the face convention of SKYBOX_FACES)."""
    y, p = np.radians(yaw), np.radians(pitch)
    forward = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), -np.sin(p)])
    right = np.array([-np.sin(y), np.cos(y), 0.0])
    down = np.cross(forward, right)
    t = (np.arange(size) + 0.5) / size * 2 - 1
    v, u = np.meshgrid(t, t, indexing="ij")
    d = forward + u[..., None] * right + v[..., None] * down  # panorama frame
    return d.reshape(-1, 3) @ PANORAMA_FROM_WORLD  # to the world: the inverse rotation


def write_matterport_tree(root, scene, house="h0", pano="p0"):
    """The files Matterport3D ships for one spot, rendered; returns the spot's centre."""
    centre = np.asarray(scene.camera, dtype=np.float64)
    base = root / house
    for folder in (
        "matterport_skybox_images",
        "undistorted_depth_images",
        "undistorted_camera_parameters",
    ):
        (base / folder).mkdir(parents=True)
    for k, (yaw, pitch) in enumerate(SKYBOX_FACES):
        rgb, _ = render_rays(scene, centre, _face_directions(yaw, pitch, FACE))
        path = base / "matterport_skybox_images" / f"{pano}_skybox{k}_sami.jpg"
        cv2.imwrite(
            str(path), rgb.reshape(FACE, FACE, 3)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100]
        )
    cx, cy = VIEW_W / 2 - 0.5, VIEW_H / 2 - 0.5
    lines = [
        "dataset matterport",
        "n_images 18",
        "depth_directory undistorted_depth_images",
        "color_directory undistorted_color_images",
        f"intrinsics_matrix {FOCAL} 0 {cx} 0 {FOCAL} {cy} 0 0 1",
    ]
    rows, cols = np.mgrid[0:VIEW_H, 0:VIEW_W]
    ray = np.stack(
        [(cols - cx) / FOCAL, (VIEW_H - 1 - rows - cy) / FOCAL, -np.ones_like(cols, float)], -1
    )
    for c, pitch in enumerate(PITCHES):
        for j in range(6):
            yaw = np.radians(60.0 * j + 10.0)
            p = np.radians(pitch)
            forward = np.array([np.cos(p) * np.cos(yaw), np.cos(p) * np.sin(yaw), np.sin(p)])
            right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
            up = np.cross(right, forward)
            rotation = np.stack([right, up, -forward], axis=1)  # camera looks along -z, +y up
            position = (
                centre + 0.08 * np.array([np.cos(yaw), np.sin(yaw), 0.0]) + [0, 0, 0.1 * (1 - c)]
            )
            world = ray.reshape(-1, 3) @ rotation.T
            _, distance = render_rays(scene, position, world)
            z = distance / np.linalg.norm(ray.reshape(-1, 3), axis=1)  # range -> z-depth
            name = f"{pano}_d{c}_{j}.png"
            depth = np.clip(np.round(z * 4000), 0, 65535).astype(np.uint16).reshape(VIEW_H, VIEW_W)
            cv2.imwrite(str(base / "undistorted_depth_images" / name), depth)
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = rotation, position
            lines.append(
                f"scan {name} {pano}_i{c}_{j}.jpg " + " ".join(f"{v:.9f}" for v in pose.ravel())
            )
    (base / "undistorted_camera_parameters" / f"{house}.conf").write_text("\n".join(lines) + "\n")
    return centre


def test_a_prepared_matterport_spot_matches_the_panorama_rendered_directly(tmp_path):
    from sphgnn.cli.prepare import main as prepare_main

    scene = dataclasses.replace(random_scene(np.random.default_rng(7)), dropout=(), windows=())
    write_matterport_tree(tmp_path / "scans", scene)
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "scenes_test.txt").write_text("h0\n")
    out = tmp_path / "m3d"
    args = ["matterport3d", "--root", str(tmp_path / "scans"), "--out", str(out), "--height", "64"]
    assert prepare_main([*args, "--splits", str(tmp_path / "splits")]) == 0
    rgb = cv2.imread(str(out / "h0" / "pano_skybox_color" / "p0.jpg"))[..., ::-1]
    depth = cv2.imread(str(out / "h0" / "pano_depth" / "p0.png"), cv2.IMREAD_UNCHANGED) / 4000.0
    # the same scene seen directly from the spot's centre, in the skybox's frame
    direct_rgb, direct_depth = render(dataclasses.replace(scene, yaw=-np.pi / 6), 64, 128)
    colour_error = np.abs(rgb.astype(float) - direct_rgb.astype(float)).mean()
    assert colour_error < 4.0, colour_error  # of 255 (measured 2.7): resampling and JPEG
    valid = depth > 0
    latitude = 90 - (np.arange(64) + 0.5) * 180 / 64
    assert valid[np.abs(latitude) < 60].all()  # the rig sees up to about 66 degrees of latitude
    assert not valid[np.abs(latitude) > 70].any()  # and nothing is made up above it
    relative = np.abs(depth[valid] - direct_depth[valid]) / direct_depth[valid]
    # a pixel is 2.8 degrees here: the z-buffer keeps the nearest point inside each pixel, the
    # direct render the one at its centre (measured: median 1.8%, 94% within 5%)
    assert np.median(relative) < 0.03 and np.mean(relative < 0.05) > 0.9, np.median(relative)
    assert (out / "matterport3d_test.txt").read_text() == (
        "h0/pano_skybox_color/p0.jpg h0/pano_depth/p0.png\n"
    )
    # the layout the Matterport3D config reads
    from sphgnn.runtime import build_dataset, load_config

    config = load_config(
        "configs/matterport3d.yaml",
        [
            f"data.root={out}",
            f"data.train_split={out / 'matterport3d_all.txt'}",
            f"data.val_split={out / 'matterport3d_all.txt'}",
            f"data.test_split={out / 'matterport3d_test.txt'}",
            "data.height=64",
            "data.width=128",
            "model.mr=3",
            "model.tr=2",
            "model.num_pools=3",
        ],
    )
    sample = build_dataset(config, "test", None, augment=False)[0]
    np.testing.assert_allclose(sample["gt"].numpy(), depth, atol=1e-6)


def test_the_camera_file_is_read_as_matterport_writes_it_and_bad_lines_are_named():
    text = (
        "dataset matterport\nintrinsics_matrix 1075.1 0 629.7 0 1075.9 522.3 0 0 1\n"
        "scan a_d0_0.png a_i0_0.jpg " + " ".join(str(v) for v in np.eye(4).ravel()) + "\n"
    )
    (view,) = parse_camera_conf(text)
    assert view.depth == "a_d0_0.png" and view.intrinsics[0, 0] == 1075.1
    assert np.array_equal(view.pose, np.eye(4))
    with pytest.raises(ValueError, match=r"m.conf:2: a scan line before any intrinsics_matrix"):
        parse_camera_conf("dataset matterport\nscan a b " + "0 " * 16, "m.conf")
    with pytest.raises(ValueError, match="lists no scan lines"):
        parse_camera_conf("dataset matterport\n")
    with pytest.raises(ValueError, match="6 square faces"):
        skybox_to_equirect([np.zeros((4, 4, 3))] * 5, 16)
