"""The command lines under bad input: one line naming the argument or file, the documented exit
code, and nothing written where nothing could be done."""

import json
import shutil

import pytest
import torch

from sphgnn.cli.evaluate import main as evaluate_main
from sphgnn.cli.predict import main as predict_main
from sphgnn.cli.train import main as train_main
from sphgnn.runtime import load_checkpoint

TINY = [
    "data.height=32",
    "data.width=64",
    "model.mr=3",
    "model.tr=1",
    "model.width=0.125",
    "data.synthetic_sizes=[4,2,2]",
    "train.batch_size=2",
    "train.epochs=1",
]


def error_of(main, args, capsys, code=2):
    assert main([str(a) for a in args]) == code
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize(
    "override, message",
    [
        ("model.kernal=mesh", "unknown config key 'model.kernal'; did you mean model.kernel"),
        ("train.epochs=0", "'train.epochs' must be a positive number"),
        ("train.batch_size=0", "'train.batch_size' must be a positive number"),
        ("data.max_depth=-1", "'data.max_depth' must be a positive number"),
        ("loss.kind=l3", "'loss.kind' must be one of"),
        ("data.height=32 data.width=64", "exceeds the spherical resolution of data.height=32"),
        ("model.num_pools=9", "model.num_pools must be in 1..model.mr"),
        ("train.device=tpu", "train.device must be auto, cpu, cuda or cuda:N"),
        ("data.dataset=3d60", "data.root (the dataset folder) is required"),
    ],
)
def test_train_refuses_bad_config_values_before_making_a_run_folder(
    tmp_path, capsys, override, message
):
    err = error_of(train_main, ["--set", *override.split(), f"output.dir={tmp_path}"], capsys)
    assert message in err
    assert not any(tmp_path.iterdir())


def test_a_misspelt_kernels_switch_ends_a_command_before_it_writes(tmp_path, capsys, monkeypatch):
    from sphgnn import backend

    monkeypatch.setattr(backend, "kernels", "c++")  # as SPHGNN_KERNELS=c++ sets it at import
    err = error_of(train_main, ["--set", *TINY, f"output.dir={tmp_path}"], capsys)
    assert "SPHGNN_KERNELS" in err and "'c++'" in err
    assert not any(tmp_path.iterdir())  # no run folder, not even its config
    err = error_of(predict_main, [tmp_path / "none.png", "--checkpoint", tmp_path / "x.pt"], capsys)
    assert "SPHGNN_KERNELS" in err


def test_train_refuses_bad_files_and_folders(tmp_path, capsys, root):
    out = [f"output.dir={tmp_path / 'runs'}"]
    assert "config file" in error_of(train_main, ["--config", tmp_path / "none.yaml"], capsys)
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [1, 2\n")
    assert "is not valid YAML" in error_of(train_main, ["--config", bad], capsys)
    assert "not found" in error_of(train_main, ["--resume", tmp_path / "no_run"], capsys)
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert "junk.pt is not a PyTorch checkpoint file" in error_of(
        train_main, ["--resume", tmp_path / "junk.pt"], capsys
    )
    err = error_of(
        train_main, ["--set", "train.init_from=" + str(tmp_path / "none.pt"), *out], capsys
    )
    assert "none.pt not found" in err and not (tmp_path / "runs").exists()
    split = tmp_path / "list.txt"
    split.write_text("a/rgb.png a/depth.png\n")
    real = [
        f"data.root={tmp_path}",
        "data.train_split=" + str(split),
        f"data.val_split={split}",
        f"data.test_split={split}",
        *out,
    ]
    err = error_of(train_main, ["--config", root / "configs" / "3d60.yaml", "--set", *real], capsys)
    assert "listed file(s) of ThreeD60 not found" in err and "list.txt:1" in err
    assert not (tmp_path / "runs").exists()  # checked before the run folder exists


def test_train_refuses_to_replace_or_redirect_a_run(tmp_path, capsys):
    args = ["--set", *TINY, f"output.dir={tmp_path}", "output.name=r", "train.max_steps=1"]
    assert train_main(args) == 0
    capsys.readouterr()
    assert "already holds a run" in error_of(train_main, args, capsys)
    err = error_of(train_main, ["--resume", tmp_path / "r", "--set", "model.width=0.5"], capsys)
    assert "--resume cannot change model.width (0.125 -> 0.5)" in err
    assert train_main([*args, "--overwrite"]) == 0


def test_every_set_flag_applies(tmp_path, capsys):
    # a second --set adds its keys; it used to replace the first (argparse's default "store")
    args = ["--set", *TINY, f"output.dir={tmp_path}", "--set", "output.name=two", "seed=3"]
    assert train_main([*args, "train.max_steps=1"]) == 0
    config = json.loads(json.dumps(load_checkpoint(tmp_path / "two" / "last.pt")["config"]))
    assert config["seed"] == 3 and config["model"]["width"] == 0.125


def test_resume_trains_into_the_folder_it_names(tmp_path, capsys):
    args = ["--set", *TINY, f"output.dir={tmp_path}", "output.name=r", "train.max_steps=1"]
    assert train_main(args) == 0
    original = (tmp_path / "r" / "last.pt").read_bytes()
    shutil.copytree(tmp_path / "r", tmp_path / "copy")
    assert train_main(["--resume", str(tmp_path / "copy"), "--set", "train.max_steps=1"]) == 0
    # the copy went on; the run it was copied from (the folder its checkpoint records) did not
    assert (tmp_path / "r" / "last.pt").read_bytes() == original
    assert load_checkpoint(tmp_path / "copy" / "last.pt")["step"] == 2
    assert load_checkpoint(tmp_path / "copy" / "last.pt")["config"]["output"]["name"] == "copy"
    capsys.readouterr()
    err = error_of(train_main, ["--resume", tmp_path / "copy", "--overwrite"], capsys)
    assert "--resume" in err and "--overwrite" in err
    (tmp_path / "empty").mkdir()
    assert "not a run folder" in error_of(train_main, ["--resume", tmp_path / "empty"], capsys)
    assert load_checkpoint(tmp_path / "copy" / "last.pt")["step"] == 2  # nothing was touched


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    assert train_main(["--set", *TINY, f"output.dir={tmp}", "output.name=r"]) == 0
    return tmp / "r" / "best.pt"


def test_evaluate_refuses_bad_checkpoints_and_keys(trained, tmp_path, capsys):
    assert "not found" in error_of(evaluate_main, ["--checkpoint", tmp_path / "x.pt"], capsys)
    err = error_of(evaluate_main, ["--checkpoint", trained, "--set", "data.maxdepth=3"], capsys)
    assert "unknown config key 'data.maxdepth'; did you mean data.max_depth" in err
    state = torch.load(trained, weights_only=True)
    no_config = {k: v for k, v in state.items() if k != "config"}
    torch.save(no_config, tmp_path / "no_config.pt")
    err = error_of(evaluate_main, ["--checkpoint", tmp_path / "no_config.pt"], capsys)
    assert "holds no run config" in err
    state["config"]["model"]["width"] = 0.25  # a config that disagrees with its weights
    torch.save(state, tmp_path / "mismatch.pt")
    err = error_of(evaluate_main, ["--checkpoint", tmp_path / "mismatch.pt"], capsys)
    assert "the weights do not fit the config's model (spheredepth, mr=3, tr=1, width=0.25" in err


def test_evaluate_exits_1_with_strict_json_when_nothing_had_valid_depth(trained, tmp_path, capsys):
    out = tmp_path / "eval"
    args = [
        "--checkpoint",
        trained,
        "--out",
        out,
        "--set",
        "data.min_depth=15",
        "data.max_depth=16",
    ]
    assert evaluate_main([str(a) for a in args]) == 1
    assert "nothing was evaluated" in capsys.readouterr().err

    def no_nan(name):
        raise AssertionError(f"metrics.json holds {name}: not strict JSON")

    saved = json.loads((out / "metrics.json").read_text(), parse_constant=no_nan)
    method = saved["methods"]["SphereDepth"]
    assert method["images"] == 0 and method["skipped"] == 2 and method["equirect"] == {}
    assert ",,," in (out / "metrics.csv").read_text()  # empty cells, not "nan"


@pytest.mark.parametrize("value", ["nan", "0", "-3", "inf"])
def test_predict_refuses_a_megapixel_limit_that_is_no_limit(tmp_path, capsys, value):
    err = error_of(
        predict_main,
        [tmp_path / "a.jpg", "--checkpoint", tmp_path / "none.pt", "--max-megapixels", value],
        capsys,
    )
    assert "--max-megapixels must be a positive number" in err and not any(tmp_path.iterdir())


def test_predict_refuses_a_bad_checkpoint(tmp_path, capsys):
    err = error_of(predict_main, [tmp_path / "a.jpg", "--checkpoint", tmp_path / "none.pt"], capsys)
    assert "none.pt not found" in err
    assert not (tmp_path / "predictions").exists()


MALLOC_PROBE = """
import ctypes, json, sys

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]

libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
import sphgnn.cli  # importing leaves the allocator alone
applied = sphgnn.cli.keep_freed_memory() if sys.argv[1] == "call" else None
before = libc.mallinfo2().hblks
block = bytearray(64 << 20)  # far above glibc's default mmap threshold
print(json.dumps({"applied": applied, "new_mmaps": libc.mallinfo2().hblks - before}))
"""


@pytest.mark.parametrize(
    "call, env, applied, mmaps",
    [
        ("import", {}, None, True),  # the library's import changes nothing
        ("call", {}, True, False),  # the CLIs' call serves large blocks from the heap
        ("call", {"SPHGNN_ALLOCATOR": "system"}, False, True),
        ("call", {"MALLOC_ARENA_MAX": "2"}, False, True),  # the user's own tuning wins
    ],
)
def test_the_clis_keep_freed_memory_and_the_import_does_not(call, env, applied, mmaps):
    import ctypes
    import os
    import subprocess
    import sys

    if not hasattr(ctypes.CDLL(None), "mallinfo2"):
        pytest.skip("needs glibc 2.33 or newer (mallinfo2)")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    clean.pop("SPHGNN_ALLOCATOR", None)
    out = subprocess.run(
        [sys.executable, "-c", MALLOC_PROBE, call],
        env={**clean, **env},
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    result = json.loads(out)
    assert result["applied"] is applied
    assert (result["new_mmaps"] > 0) is mmaps


def test_a_diverging_loss_stops_training_naming_the_step(tmp_path, capsys):
    args = ["--set", *TINY, f"output.dir={tmp_path}", "output.name=r", "train.epochs=2"]
    # an absurd rate under the unbounded L1 loss: the depths (and the loss) run away
    wild = [*args, "train.lr=1e6", "train.log_every=1", "loss.kind=abs"]
    assert train_main([str(a) for a in wild]) == 1
    err = capsys.readouterr().err.split("\r")[-1]  # after the progress bar
    assert err.startswith("error: training diverged at step 2") and "train.lr" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r" / ".lock").exists()  # the folder is free again
    for name in ("history.json", "val_metrics.json"):  # what was written is strict JSON
        path = tmp_path / "r" / name
        if path.exists():
            json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{name}: {c}"))
    # the same run at a sane rate trains
    assert train_main([*args, "output.name=ok", "loss.kind=abs"]) == 0


def test_the_error_boundary_turns_each_kind_of_error_into_one_line_and_its_code(capsys):
    import errno
    import signal

    from sphgnn.cli import EXIT_INTERNAL, describe_error, error_boundary

    full = OSError(errno.ENOSPC, "No space left on device", "runs/r/last.pt")
    assert describe_error(full) == ("runs/r/last.pt: No space left on device", 2)
    moved = OSError(errno.EACCES, "Permission denied", "a.tmp", None, "a.onnx")
    assert describe_error(moved) == ("a.tmp -> a.onnx: Permission denied", 2)
    missing = ModuleNotFoundError("No module named 'onnxruntime'", name="onnxruntime")
    assert describe_error(missing) == (
        "onnxruntime is not installed: pip install 'sphgnn[onnx]'",
        2,
    )
    assert describe_error(MemoryError())[1] == 1
    assert describe_error(ValueError("--x: bad\nmore detail")) == ("--x: bad", 2)
    carried = RuntimeError("run failed")
    carried.exit_code = 1
    assert describe_error(carried) == ("run failed", 1)
    text, code = describe_error(RuntimeError("boom"))
    assert code == EXIT_INTERNAL and "internal error RuntimeError: boom" in text
    assert "--debug" in text

    def raising(exc):
        @error_boundary
        def main(argv=None):
            raise exc

        return main

    assert raising(full)([]) == 2
    err = capsys.readouterr().err
    assert err == "error: runs/r/last.pt: No space left on device\n"
    with pytest.raises(OSError):
        raising(full)(["--debug"])  # the traceback when asked for
    stop = KeyboardInterrupt("interrupted by SIGTERM: saved last.pt")
    stop.signal = signal.SIGTERM
    assert raising(stop)([]) == 143 and "interrupted by SIGTERM" in capsys.readouterr().err
    assert raising(KeyboardInterrupt())([]) == 130


def test_the_environment_variable_shows_the_traceback(monkeypatch):
    from sphgnn.cli import DEBUG_ENV, error_boundary

    @error_boundary
    def main(argv=None):
        raise ValueError("bad")

    monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(ValueError, match="bad"):
        main([])
    monkeypatch.setenv(DEBUG_ENV, "0")
    assert main([]) == 2


def test_outputs_that_cannot_be_written_are_refused_before_the_work(trained, tmp_path, capsys):
    from sphgnn.cli.export import main as export_main

    blocker = tmp_path / "file"
    blocker.write_text("")
    # export: checked before the checkpoint is even read (minutes of export work come after)
    err = error_of(export_main, [tmp_path / "none.pt", blocker / "model.onnx"], capsys)
    assert f"{blocker} is a file, not a folder" in err
    err = error_of(export_main, [tmp_path / "none.pt", tmp_path], capsys)
    assert "is a folder; expected the path of a file" in err
    # evaluate --out: a file, or under one
    for out in (blocker, blocker / "eval"):
        err = error_of(evaluate_main, ["--checkpoint", trained, "--out", out], capsys)
        assert "the evaluation folder (--out)" in err and str(blocker) in err
    err = error_of(
        predict_main, [tmp_path / "a.jpg", "--checkpoint", trained, "--out", blocker], capsys
    )
    assert f"--out {blocker} exists and is not a folder" in err
    assert blocker.read_text() == ""  # nothing was written over it


@pytest.mark.parametrize("script", ["train", "evaluate", "predict", "export"])
def test_every_command_line_shows_a_traceback_only_with_debug(tmp_path, script):
    import subprocess
    import sys

    args = {
        "train": ["--config", tmp_path / "none.yaml"],
        "evaluate": ["--checkpoint", tmp_path / "none.pt"],
        "predict": [tmp_path / "a.jpg", "--checkpoint", tmp_path / "none.pt"],
        "export": [tmp_path / "none.pt", tmp_path / "m.onnx"],
    }[script]
    command = [sys.executable, "-m", f"sphgnn.cli.{script}", *map(str, args)]
    plain = subprocess.run(command, capture_output=True, text=True)
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert len(plain.stderr.strip().splitlines()) == 1 and "none." in plain.stderr
    debug = subprocess.run([*command, "--debug"], capture_output=True, text=True)
    assert debug.returncode != 0 and "Traceback (most recent call last)" in debug.stderr


def test_wrong_kinds_of_file_and_value_are_named_for_what_they_are(trained, tmp_path, capsys):
    err = error_of(evaluate_main, ["--checkpoint", trained.parent], capsys)
    assert "is a folder, not a checkpoint file (a run folder: pass its best.pt" in err
    picture = tmp_path / "photo.pt"
    picture.write_bytes(b"\xff\xd8\xff\xe0" + b"\0" * 64)  # a JPEG named like a checkpoint
    err = error_of(evaluate_main, ["--checkpoint", picture], capsys)
    assert "photo.pt is not a PyTorch checkpoint file" in err and "weights_only" not in err
    err = error_of(train_main, ["--set", "train.epochs=[1"], capsys)
    assert "override 'train.epochs=[1': the value is not valid YAML" in err
    err = error_of(predict_main, [picture, "--checkpoint", trained, "--device", "gpu"], capsys)
    assert "device must be auto, cpu, cuda or cuda:N, got 'gpu'" in err
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(bytes(range(128, 256)))
    assert "binary.yaml is not text" in error_of(train_main, ["--config", binary], capsys)
    for base in ("3", "[a.yaml, b.yaml]"):
        config = tmp_path / "based.yaml"
        config.write_text(f"base: {base}\n")
        err = error_of(train_main, ["--config", config], capsys)
        assert "based.yaml: 'base' must be the path of another config" in err
    bom = tmp_path / "bom.yaml"
    bom.write_bytes("\ufefftrain:\n  epochs: 1\n".encode())  # Windows editors' byte order mark
    assert train_main(["--config", str(bom), "--set", *TINY, f"output.dir={tmp_path}"]) == 0


def test_a_config_on_another_sphere_than_the_weights_is_refused(trained, tmp_path, capsys):
    state = torch.load(trained, weights_only=True)
    assert state["sphere"] == {"faces": 20 * 4**3, "depths_per_face": 4}  # TINY: mr 3, tr 1
    # the record is checked before the weights: a mesh conv's weights would fit other levels
    smaller = ["model.mr=2", "model.tr=2", "model.num_pools=2"]
    err = error_of(evaluate_main, ["--checkpoint", trained, "--set", *smaller], capsys)
    assert "was trained on 1280 faces x 4 depths; the config asks for 320 x 16" in err
    state["config"]["model"].update(mr=2, tr=2, num_pools=2)  # edited into its own config
    torch.save(state, tmp_path / "edited.pt")
    err = error_of(evaluate_main, ["--checkpoint", tmp_path / "edited.pt"], capsys)
    assert "(model.mr=2, model.tr=2)" in err


def test_a_model_too_wide_for_the_memory_is_refused_before_a_run_folder(
    tmp_path, capsys, monkeypatch
):
    from sphgnn.runtime import build

    monkeypatch.setattr(build, "free_memory", lambda device: 2**10)  # a machine with 1 KiB free
    err = error_of(train_main, ["--set", *TINY, f"output.dir={tmp_path}"], capsys)
    assert "model.width=0.125 gives" in err and "GiB, and cpu has 0.0 GiB free" in err
    assert "lower model.width" in err and not any(tmp_path.iterdir())
    monkeypatch.setattr(build, "free_memory", lambda device: None)  # unknown: no refusal
    assert train_main(["--set", *TINY, "train.max_steps=1", f"output.dir={tmp_path}"]) == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--train-only", "--report-only"], "--train-only writes no report"),
        (["--threads", "0"], "--threads must be at least 1"),
    ],
)
def test_the_study_refuses_contradicting_flags_in_one_line(root, args, message):
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, str(root / "scripts" / "results.py"), *args],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr
