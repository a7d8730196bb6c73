"""Training, resume, distributed training, evaluation and prediction on tiny synthetic runs."""

import json
import logging
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
import trimesh

from sphgnn import backend, mesh, sampling
from sphgnn.data import render_panorama
from sphgnn.images import DEPTH_PNG_SCALE
from sphgnn.inference import DepthPredictor
from sphgnn.metrics import HIGHER_IS_BETTER, depth_metrics
from sphgnn.runtime import (
    INTERPOLATIONS,
    ConfigError,
    build_dataset,
    build_model,
    evaluate_checkpoint,
    load_checkpoint,
    load_config,
    precision,
    to_equirect,
)
from sphgnn.runtime.checkpoint import checkpoint_config, load_weights
from sphgnn.runtime.config import config_changes
from sphgnn.runtime.evaluation import CONSTANT, strict_json
from sphgnn.training import Trainer


def test_a_few_steps_reduce_the_loss_by_a_clear_factor(tmp_path, tiny_config):
    torch.manual_seed(0)
    trainer = Trainer(tiny_config(tmp_path, "train.lr=2e-3", "train.scheduler=none"))
    batch = next(iter(trainer._loader(trainer.train_set)))
    first = trainer.train_step(batch)
    for _ in range(40):
        last = trainer.train_step(batch)
    assert last < first / 2


def test_a_step_after_validation_trains_every_module_again(tmp_path, tiny_config):
    trainer = Trainer(tiny_config(tmp_path), progress=False)
    batch = torch.utils.data.default_collate([trainer.train_set[i] for i in range(2)])
    trainer.train_step(batch)
    trainer.validate()  # evaluates in eval mode
    assert not any(m.training for m in trainer.model.modules())
    norms = [m for m in trainer.model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    before = [m.running_mean.clone() for m in norms]
    trainer.train_step(batch)
    assert all(m.training for m in trainer.model.modules())
    # each BatchNorm normalised by the batch's statistics and moved its running ones
    assert norms and all(not torch.equal(b, m.running_mean) for b, m in zip(before, norms))
    trainer.close()


@pytest.mark.slow
def test_resume_after_an_interruption_gives_the_same_weights(tmp_path, tiny_config):
    full = Trainer(tiny_config(tmp_path / "a"))
    full.fit()
    interrupted = Trainer(
        tiny_config(tmp_path / "b", "train.max_steps=3")
    )  # stops inside epoch 1 of 2
    interrupted.fit()
    state = load_checkpoint(tmp_path / "b" / "run" / "last.pt")
    assert (state["epoch"], state["batch_in_epoch"], state["step"]) == (0, 3, 3)
    first_part = state["train_seconds"]
    assert 0 < first_part <= interrupted.train_seconds
    resumed = Trainer(tiny_config(tmp_path / "b"), resume=tmp_path / "b" / "run")
    assert resumed.train_seconds == first_part  # carried over, nothing counted before fit
    resumed.fit()
    assert resumed.step == full.step == 8 and resumed.history == full.history
    # the training time counts both processes' share: the second alone trained 5 of 8 steps
    assert resumed.train_seconds > first_part + 0.2 * full.train_seconds
    for (name, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), name
    for f in ("config.yaml", "last.pt", "best.pt", "val_metrics.json", "history.json"):
        assert (tmp_path / "a" / "run" / f).is_file()
    assert list((tmp_path / "a" / "run" / "tb").iterdir())  # TensorBoard events


DDP_WORKER = """
import json, os, sys, torch
from sphgnn.runtime import Config
from sphgnn.training import Trainer
config = Config.from_dict(json.loads(open(sys.argv[1]).read()))
trainer = Trainer(config, progress=False)
trainer.fit()
torch.save(trainer.model.state_dict(), os.path.join(sys.argv[2], f"rank{trainer.rank}.pt"))
"""


@pytest.mark.slow
def test_two_process_gloo_run_agrees_on_the_weights(tmp_path, tiny_config):
    config = tiny_config(tmp_path, "train.epochs=1")
    (tmp_path / "config.json").write_text(json.dumps(config.to_dict()))
    (tmp_path / "worker.py").write_text(DDP_WORKER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--standalone",
            str(tmp_path / "worker.py"),
            str(tmp_path / "config.json"),
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    a, b = torch.load(tmp_path / "rank0.pt"), torch.load(tmp_path / "rank1.pt")
    for key in a:
        # BatchNorm statistics are per process
        if "running" not in key and "num_batches" not in key:
            assert torch.equal(a[key], b[key]), key
    assert (
        load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 2
    )  # 8 panoramas / (2 ranks x batch 2)


def test_evaluate_writes_well_formed_files(checkpoint, tmp_path):
    results = evaluate_checkpoint(
        checkpoint, "test", out_dir=tmp_path, panels=1, point_clouds=1, baseline=True
    )
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert set(saved["methods"]) == {"SphereDepth", "constant median"}
    for method in saved["methods"].values():
        assert method["images"] == 2 and set(method["equirect"]) == {
            "MRE",
            "MAE",
            "RMSE",
            "RMSE_log",
            "delta1",
            "delta2",
            "delta3",
        }
        assert 0 <= method["equirect"]["delta1"] <= 1 and method["sphere"]["MAE"] > 0
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("method,grid,MRE") and len(rows) == 5
    panel = cv2.imread(saved["panels"][0])
    assert panel.shape == (32, 3 * 64, 3)
    cloud = trimesh.load(saved["point_clouds"][0])
    assert len(cloud.vertices) > 100 and results["baseline_depth"] > 0


def test_predict_any_size_and_clear_errors(checkpoint, tmp_path, root):
    rgb, _ = render_panorama(5, 1, 50, 100)
    odd = cv2.resize(rgb, (101, 50))  # not exactly 2:1, as real 360 cameras give
    src = tmp_path / "pano.jpg"
    cv2.imwrite(str(src), odd[..., ::-1])
    out = DepthPredictor(checkpoint).predict_file(src, tmp_path / "out")
    depth = cv2.imread(str(out["depth"]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (50, 101)
    assert 0.1 < np.median(depth) / DEPTH_PNG_SCALE < 20
    assert cv2.imread(str(out["preview"])).shape == (50, 101, 3)
    assert b"up axis +z" in out["ply"].read_bytes()[:400]
    bad = tmp_path / "notes.txt"
    bad.write_text("not an image")
    square = tmp_path / "square.png"
    cv2.imwrite(str(square), np.zeros((40, 40, 3), np.uint8))
    proc = subprocess.run(
        [
            sys.executable,
            str(root / "scripts" / "predict.py"),
            str(bad),
            str(square),
            str(src),
            "--checkpoint",
            str(checkpoint),
            "--out",
            str(tmp_path / "cli"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert (
        "notes.txt is not a readable image" in proc.stderr
        and "not an equirectangular panorama" in proc.stderr
    )
    assert (tmp_path / "cli" / "pano_depth.png").is_file()  # the good one still ran


def test_bad_config_keys_and_missing_checkpoints(tmp_path, root):
    with pytest.raises(
        ConfigError, match="unknown config key 'train.epoch'; did you mean train.epochs"
    ):
        load_config(None, ["train.epoch=3"])
    with pytest.raises(ConfigError, match="'train.lr' expects float, got 'fast'"):
        load_config(None, ["train.lr=fast"])
    with pytest.raises(ConfigError, match="must look like key.sub=value"):
        load_config(None, ["train.lr"])
    with pytest.raises(ConfigError, match="config file .*nope.yaml not found"):
        load_config(tmp_path / "nope.yaml")
    assert load_config(None, ["train.lr=1"]).train.lr == 1.0
    with pytest.raises(FileNotFoundError, match="checkpoint .*missing.pt not found"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="junk.pt is not a PyTorch checkpoint file"):
        load_checkpoint(tmp_path / "junk.pt")
    (tmp_path / "cut.pt").write_bytes(b"PK\x03\x04" + b"\0" * 60)  # a zip, but no checkpoint
    with pytest.raises(ValueError, match="cut.pt is not a readable sphgnn checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")
    for script, args in (
        ("train.py", ["--set", "model.kernal=mesh"]),
        ("evaluate.py", ["--checkpoint", str(tmp_path / "missing.pt")]),
    ):
        proc = subprocess.run(
            [sys.executable, str(root / "scripts" / script), *args], capture_output=True, text=True
        )
        assert proc.returncode == 2 and proc.stderr.startswith("error: ")


def test_every_shipped_config_loads(root):
    for path in sorted((root / "configs").glob("*.yaml")):
        if path.name == "results.yaml":  # the study of scripts/results.py, not a run config
            continue
        config = load_config(
            path,
            [
                "data.root=/data",
                "data.train_split=a.txt",
                "data.val_split=b.txt",
                "data.test_split=c.txt",
            ]
            if "synthetic" not in path.name
            else [],
        )
        assert config.output.name == path.stem


def test_each_ablation_is_the_paper_model_with_its_one_change(root):
    data = ["data.root=/data", "data.train_split=a", "data.val_split=b", "data.test_split=c"]
    paper = load_config(root / "configs" / "3d60_paper.yaml", data)
    changed = {}
    for path in sorted((root / "configs").glob("ablation_*.yaml")):
        assert "base: 3d60_paper.yaml" in path.read_text()  # starts from it, repeats nothing
        diff = config_changes(paper, load_config(path, data))
        changed[path.stem] = sorted(k for k in diff if k != "output.name")
    assert changed == {
        "ablation_kernel_subdivnet": ["model.kernel"],
        "ablation_labelling_native": ["model.labelling"],
        "ablation_loss_abs": ["loss.kind"],
        "ablation_loss_berhu": ["loss.kind"],
        "ablation_mr5_tr1": ["model.tr"],
        "ablation_mr6_tr1": ["model.mr", "model.tr"],
    }


@pytest.mark.slow
@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_ctrl_c_or_sigterm_saves_a_resumable_checkpoint_and_exits_cleanly(
    tmp_path, root, signame, code
):
    import re
    import signal
    import threading

    args = [
        sys.executable,
        str(root / "scripts" / "train.py"),
        "--set",
        "data.height=32",
        "data.width=64",
        "data.synthetic_sizes=[400,2,2]",
        "model.mr=3",
        "model.tr=1",
        "model.width=0.125",
        "train.batch_size=2",
        f"output.dir={tmp_path}",
        "output.name=run",
    ]
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.stdout.readline().startswith("run folder:")
    err_text, stepped = [], threading.Event()

    def read_stderr():  # the progress bar: interrupt once two steps of the 200 are done
        while chunk := proc.stderr.read(1):
            err_text.append(chunk)
            if chunk in "\r\n" and re.search(r"\b([2-9]|\d\d+)/200\b", "".join(err_text[-200:])):
                stepped.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    assert stepped.wait(timeout=120), "".join(err_text)[-2000:]
    proc.send_signal(getattr(signal, signame))
    out = proc.stdout.read()
    proc.wait(timeout=60)
    reader.join(timeout=10)
    err = "".join(err_text)
    assert proc.returncode == code, err[-2000:]
    assert (
        f"interrupted by {signame}: saved" in err and "--resume" in err and "Traceback" not in err
    )
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert state["epoch"] == 0 and 2 <= state["batch_in_epoch"] == state["step"] < 200
    assert "checkpoints:" not in out  # the run did not claim to finish
    # the CLI resumes from the run folder with the run's own config (and overrides on top)
    proc = subprocess.run(
        [
            sys.executable,
            str(root / "scripts" / "train.py"),
            "--resume",
            str(tmp_path / "run"),
            "--set",
            "train.max_steps=1",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    after = load_checkpoint(tmp_path / "run" / "last.pt")
    assert after["step"] == state["step"] + 1 and after["config"]["model"]["width"] == 0.125


@pytest.mark.parametrize("labelling", ["native", "north"])
def test_smooth_output_interpolates_across_faces_and_beats_facets_on_a_smooth_scene(labelling):
    mr, tr, h, w = 3, 1, 64, 128
    centers = mesh.face_centers(mr + tr)
    truth = lambda d: 3.0 + d[..., 0] + 0.5 * d[..., 1] ** 2  # noqa: E731  a smooth depth field
    packed = sampling.pack_subfaces(truth(centers)[:, None], tr, labelling)
    expect = truth(sampling.pixel_directions(h, w))
    errors = {
        mode: np.abs(to_equirect(packed, tr, h, w, labelling, mode) - expect).mean()
        for mode in INTERPOLATIONS
    }
    assert errors["smooth"] < 0.5 * errors["nearest"]
    faces = sampling.pixel_faces(
        mr + tr, h, w
    )  # nearest: every pixel takes its face's value (facets)
    np.testing.assert_array_equal(
        to_equirect(packed, tr, h, w, labelling, "nearest"), truth(centers)[faces]
    )
    assert (
        np.mean(to_equirect(packed, tr, h, w, labelling, "smooth") != truth(centers)[faces]) > 0.9
    )
    with pytest.raises(ValueError, match="interpolation must be one of"):
        to_equirect(packed, tr, h, w, labelling, "bicubic")


def test_evaluate_and_predict_honour_the_interpolation(checkpoint, tmp_path):
    rgb, _ = render_panorama(5, 1, 32, 64)
    maps = {
        mode: DepthPredictor(checkpoint, interpolation=mode).predict(rgb) for mode in INTERPOLATIONS
    }
    assert not np.allclose(maps["smooth"], maps["nearest"])
    assert np.mean(maps["smooth"] != maps["nearest"]) > 0.9
    default = DepthPredictor(checkpoint)
    assert default.config.model.interpolation == "smooth"
    np.testing.assert_array_equal(default.predict(rgb), maps["smooth"])
    for mode in INTERPOLATIONS:
        results = evaluate_checkpoint(
            checkpoint, "test", out_dir=tmp_path / mode, interpolation=mode
        )
        assert results["interpolation"] == mode
    a, b = (
        json.loads((tmp_path / m / "metrics.json").read_text())["methods"]["SphereDepth"][
            "equirect"
        ]["MAE"]
        for m in INTERPOLATIONS
    )
    assert a != b


class _Payload:
    """Unpickling this runs a shell command: what a malicious checkpoint would carry."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_checkpoints_are_plain_data_and_code_is_never_run(checkpoint, tmp_path, root):
    import pickle

    state = torch.load(
        checkpoint, weights_only=True
    )  # our own checkpoints load without unpickling code
    assert state["format"] == 2 and state["rng"]["numpy"]["key"].dtype == torch.int64
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": 2, "model": {}, "x": _Payload(marker)}, evil, pickle_module=pickle)
    with pytest.raises(
        ValueError, match="holds objects other than tensors and plain data.*refused"
    ):
        load_checkpoint(evil)
    proc = subprocess.run(
        [
            sys.executable,
            str(root / "scripts" / "predict.py"),
            str(tmp_path / "x.jpg"),
            "--checkpoint",
            str(evil),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "refused" in proc.stderr
    assert not marker.exists()  # nothing was executed
    old = tmp_path / "old.pt"
    torch.save({"format": 1, "model": {}}, old)
    with pytest.raises(ValueError, match="has format 1, this sphgnn reads format 2"):
        load_checkpoint(old)


def test_strict_json_turns_every_non_finite_float_into_null():
    value = {"a": float("nan"), "b": [1.5, float("inf"), (float("-inf"), 2)], "c": {"d": 3}}
    assert strict_json(value) == {"a": None, "b": [1.5, None, [None, 2]], "c": {"d": 3}}
    # what metrics.json and history.json hold parses as strict JSON
    json.loads(json.dumps(strict_json(value), allow_nan=False))


def test_the_constant_baseline_predicts_the_median_training_depth(checkpoint, tmp_path):
    results = evaluate_checkpoint(checkpoint, "test", out_dir=tmp_path, baseline=True)
    config = checkpoint_config(load_checkpoint(checkpoint), checkpoint)
    d = config.data
    train = build_dataset(config, "train", None, augment=False)
    depths = np.concatenate([train[i]["gt"].numpy().ravel() for i in range(len(train))])
    median = float(np.median(depths[depths > d.min_depth]))
    assert results["baseline_depth"] == pytest.approx(median, rel=1e-6)
    test = build_dataset(config, "test", None, augment=False)
    mre = [
        depth_metrics(np.full_like(gt, median), gt, d.max_depth, d.min_depth)["MRE"]
        for gt in (test[i]["gt"].numpy() for i in range(len(test)))
    ]
    assert results["methods"][CONSTANT]["equirect"]["MRE"] == pytest.approx(np.mean(mre))


@pytest.mark.parametrize("metric", ["MRE", "delta3"])
def test_best_pt_holds_the_best_validation_of_the_run(tmp_path, tiny_config, metric):
    config = tiny_config(tmp_path, "train.epochs=3", f"train.best_metric={metric}")
    trainer = Trainer(config, progress=False)
    trainer.fit()
    values = [h["equirect"][metric] for h in trainer.history]
    pick = max if metric in HIGHER_IS_BETTER else min
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["best"] == pick(values) and len(set(values)) > 1
    # best.pt is the state right after the best validation
    assert best["epoch"] == trainer.history[values.index(pick(values))]["epoch"]


def test_weights_that_do_not_fit_exactly_are_refused(checkpoint):
    config = checkpoint_config(load_checkpoint(checkpoint), checkpoint)
    weights = load_checkpoint(checkpoint)["model"]
    model = build_model(config)
    load_weights(model, weights, checkpoint, config)  # the run's own weights fit
    missing = dict(list(weights.items())[1:])
    with pytest.raises(ValueError, match="do not fit"):
        load_weights(build_model(config), missing, checkpoint, config)
    extra = {**weights, "stray.weight": torch.zeros(1)}
    with pytest.raises(ValueError, match="do not fit"):
        load_weights(build_model(config), extra, checkpoint, config)


@pytest.mark.parametrize("precision, dtype", [("fp32", torch.float32), ("bf16", torch.bfloat16)])
def test_bf16_training_multiplies_in_bf16_and_keeps_fp32_weights(
    tmp_path, tiny_config, precision, dtype
):
    trainer = Trainer(tiny_config(tmp_path, f"train.precision={precision}"), progress=False)
    seen = []
    conv = next(m for m in trainer.model.modules() if type(m).__name__.endswith("MeshConv"))
    conv.register_forward_hook(lambda module, args, out: seen.append(out.dtype))
    batch = torch.utils.data.default_collate([trainer.train_set[i] for i in range(2)])
    before = [p.detach().clone() for p in trainer.model.parameters()]
    # every layer on the bf16 product: by default autocast leaves the narrow layers' features in
    # fp32 (the AMX kernels, or the fp32 kernel: tests/test_stencil_linear.py), which would hide
    # what this checks
    with backend.switches(
        kernel_stencil_linear_amx=False, kernel_stencil_linear_autocast_max_channels=0
    ):
        loss = trainer.train_step(batch)
    assert seen and set(seen) == {dtype}  # the products ran at the precision asked for
    assert torch.isfinite(loss)
    params = list(trainer.model.parameters())
    assert all(p.dtype == torch.float32 for p in params)  # fp32 master weights ...
    assert any(not torch.equal(a, p) for a, p in zip(before, params))  # ... that were updated
    trainer.close()


@pytest.mark.parametrize(
    "machine, avx512_bf16, amx, native",
    [
        ("x86_64", False, False, False),  # AVX2 only (AMD Zen 2 and the like): emulated
        ("x86_64", True, False, True),
        ("x86_64", False, True, True),
        ("aarch64", False, False, True),  # the probes are x86's: no verdict, no warning
    ],
)
def test_bf16_without_native_units_is_said_once_naming_the_setting(
    monkeypatch, caplog, tmp_path, tiny_config, machine, avx512_bf16, amx, native
):
    monkeypatch.setattr(precision.platform, "machine", lambda: machine)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    assert precision.native_bf16("cpu") is native
    with caplog.at_level(logging.WARNING, logger=precision.log.name):
        Trainer(tiny_config(tmp_path, "train.precision=bf16"), progress=False).close()
        Trainer(tiny_config(tmp_path / "fp32"), progress=False).close()  # fp32: never
    said = [r.getMessage() for r in caplog.records if r.name == precision.log.name]
    assert len(said) == (0 if native else 1)  # once, for the bf16 run only
    if not native:
        assert said[0].startswith("train.precision=bf16 on this CPU, which has no native bfloat16")
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported")  # a torch that cannot tell
    assert precision.native_bf16("cpu")
    # a GPU counts only with bf16 units: torch's default answer includes emulation
    monkeypatch.setattr(
        torch.cuda, "is_bf16_supported", lambda including_emulation=True: including_emulation
    )
    assert not precision.native_bf16("cuda")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=precision.log.name):
        assert precision.warn_if_emulated("cuda:0", "bf16", "train.precision")
    assert caplog.records[-1].getMessage().startswith("train.precision=bf16 on cuda:0, which has")


def test_two_mixed_precisions_at_once_are_refused(tmp_path, tiny_config):
    with pytest.raises(ConfigError, match="train.amp .* and train.precision=bf16 .* choose one"):
        tiny_config(tmp_path, "train.amp=true", "train.precision=bf16")
    with pytest.raises(ConfigError, match="'train.precision' must be one of 'fp32', 'bf16'"):
        tiny_config(tmp_path, "train.precision=fp8")
