"""One run per folder, resume that keeps what it trains, exact resume after Ctrl-C anywhere."""

import json
import os
import signal
import subprocess
import sys

import pytest
import torch

from sphgnn.runtime import ConfigError, load_checkpoint
from sphgnn.training import Trainer, TrainingInterrupted
from sphgnn.training.lock import LOCK_NAME, RunLockedError


def weights_equal(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_one_process_per_run_folder_and_stale_locks_are_taken_over(tmp_path, tiny_config):
    first = Trainer(tiny_config(tmp_path), progress=False)
    with pytest.raises(RunLockedError, match=rf"is in use by process {os.getpid()}"):
        Trainer(tiny_config(tmp_path), progress=False)
    first.close()
    assert not (tmp_path / "run" / LOCK_NAME).exists()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a pid that no longer runs
    lock = tmp_path / "run" / LOCK_NAME
    lock.write_text(json.dumps({"host": os.uname().nodename, "pid": gone.pid, "started": 0}))
    Trainer(tiny_config(tmp_path), progress=False).close()  # stale: taken over
    assert not lock.exists()


def test_a_folder_with_a_run_is_never_replaced_silently(tmp_path, tiny_config):
    Trainer(tiny_config(tmp_path, "train.max_steps=1"), progress=False).fit()
    (tmp_path / "run" / ".last.pt.x1.tmp").write_bytes(b"left by a kill")
    with pytest.raises(ConfigError, match="already holds a run .*--resume.*--overwrite"):
        Trainer(tiny_config(tmp_path), progress=False)
    assert load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 1  # untouched
    (tmp_path / "run" / "eval_test").mkdir()  # evaluate's output of the run replaced
    (tmp_path / "run" / "eval_test" / "metrics.json").write_text("{}")
    (tmp_path / "run" / "notes.txt").write_text("mine")  # not a run's file
    again = Trainer(tiny_config(tmp_path, "train.max_steps=2"), progress=False, overwrite=True)
    assert not (tmp_path / "run" / "last.pt").exists()  # the earlier run was removed, and said so
    assert not (tmp_path / "run" / "eval_test").exists()  # its evaluation went with it
    assert (tmp_path / "run" / "notes.txt").read_text() == "mine"  # what no run writes stays
    assert not list((tmp_path / "run").glob(".*.tmp"))  # stale temporaries removed
    again.fit()
    assert load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 2


def test_resume_may_only_change_how_long_and_where(tmp_path, tiny_config):
    Trainer(tiny_config(tmp_path, "train.max_steps=2"), progress=False).fit()
    run = tmp_path / "run"
    with pytest.raises(ConfigError, match=r"--resume cannot change model.width \(0.125 -> 0.25\)"):
        Trainer(tiny_config(tmp_path, "model.width=0.25"), resume=run, progress=False)
    longer = Trainer(
        tiny_config(tmp_path, "train.epochs=3", "train.max_steps=1"), resume=run, progress=False
    )
    assert longer.scheduler.T_max == 3 * longer.steps_per_epoch  # the schedule runs to the new end
    longer.fit()
    record = json.loads((run / "resumes.json").read_text())
    assert record[-1]["changed"]["train.epochs"] == [2, 3] and record[-1]["step"] == 2
    saved = load_checkpoint(run / "last.pt")["config"]
    assert saved["train"]["epochs"] == 3
    assert "epochs: 3" in (run / "config.yaml").read_text()  # config.yaml is last.pt's config


def _interrupt_at(trainer, method, call, signum=signal.SIGINT):
    """Send this process ``signum`` at the start of the ``call``-th call of
    ``trainer.<method>``."""
    real, count = getattr(trainer, method), [0]

    def wrapped(*args, **kwargs):
        count[0] += 1
        if count[0] == call:
            os.kill(os.getpid(), signum)
        return real(*args, **kwargs)

    setattr(trainer, method, wrapped)


@pytest.mark.slow
@pytest.mark.parametrize(
    "method, call, signum",
    [
        ("train_step", 3, signal.SIGINT),
        ("validate", 1, signal.SIGINT),
        ("train_step", 3, signal.SIGTERM),
        ("validate", 1, signal.SIGUSR1),
    ],
)
def test_a_stop_signal_inside_a_step_or_a_validation_resumes_bit_identically(
    tmp_path, tiny_config, method, call, signum
):
    full = Trainer(tiny_config(tmp_path / "a"), progress=False)
    full.fit()
    cut = Trainer(tiny_config(tmp_path / "b"), progress=False)
    before = signal.getsignal(signum)
    _interrupt_at(cut, method, call, signum)
    with pytest.raises(TrainingInterrupted, match=f"interrupted by {signum.name}: saved") as info:
        cut.fit()
    assert info.value.signal == signum
    assert signal.getsignal(signum) == before  # the handler is given back
    assert not (tmp_path / "b" / "run" / ".lock").exists()
    state = load_checkpoint(tmp_path / "b" / "run" / "last.pt")
    if method == "train_step":  # the step in flight finished; nothing of a later one is saved
        assert (state["step"], state["pending_validation"]) == (3, False)
    else:  # the first epoch is done, its validation still due
        assert (state["epoch"], state["pending_validation"], state["history"]) == (1, True, [])
    resumed = Trainer(tiny_config(tmp_path / "b"), resume=tmp_path / "b" / "run", progress=False)
    resumed.fit()
    assert resumed.step == full.step and resumed.history == full.history
    assert weights_equal(resumed.model, full.model)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kill_9_at_a_random_point_then_resume_gives_the_same_run(tmp_path, tiny_config, seed):
    import random
    import time

    full = Trainer(tiny_config(tmp_path / "a", "train.epochs=3"), progress=False)
    full.fit()
    config = tiny_config(tmp_path / "b", "train.epochs=3")
    (tmp_path / "config.json").write_text(json.dumps(config.to_dict()))
    worker = (
        "import json, sys\\n"
        "from sphgnn.training import Config, Trainer\\n"
        "Trainer(Config.from_dict(json.load(open(sys.argv[1]))), progress=False).fit()\\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", worker, str(tmp_path / "config.json")],
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    run = tmp_path / "b" / "run"
    while not (run / "config.yaml").exists() and proc.poll() is None:  # wait until it trains
        time.sleep(0.05)
    time.sleep(random.Random(seed).uniform(0.0, 3.0))  # anywhere: a step, a validation, a write
    proc.kill()
    proc.wait()
    if (run / "last.pt").exists():
        resumed = Trainer(config, resume=run, progress=False)  # the dead process's lock is stale
    else:  # killed before the first checkpoint: nothing to resume, a fresh start is allowed
        resumed = Trainer(config, progress=False, overwrite=True)
    resumed.fit()
    assert resumed.step == full.step and resumed.history == full.history
    assert weights_equal(resumed.model, full.model)


def test_save_every_steps_bounds_what_a_crash_loses(tmp_path, tiny_config):
    """A crash that saves nothing (as kill -9) mid-epoch: last.pt is from the last multiple of
    train.save_every_steps, and the resumed run is the run never stopped."""
    full = Trainer(tiny_config(tmp_path / "a"), progress=False)
    full.fit()
    cut = Trainer(tiny_config(tmp_path / "b", "train.save_every_steps=2"), progress=False)
    real, calls = cut.train_step, [0]

    def crash(batch):
        calls[0] += 1
        if calls[0] == 4:  # inside the first epoch (4 batches of 2)
            raise RuntimeError("power cut")
        return real(batch)

    cut.train_step = crash
    with pytest.raises(RuntimeError, match="power cut"):
        cut.fit()
    state = load_checkpoint(tmp_path / "b" / "run" / "last.pt")
    assert (state["epoch"], state["step"]) == (0, 2)  # saved at step 2, step 3 lost
    resumed = Trainer(tiny_config(tmp_path / "b"), resume=tmp_path / "b" / "run", progress=False)
    resumed.fit()
    assert resumed.step == full.step and resumed.history == full.history
    assert weights_equal(resumed.model, full.model)


def test_a_lock_tells_a_reused_pid_or_a_reboot_from_its_owner(tmp_path):
    from sphgnn.training.lock import RunLock, boot_id, owner_alive, process_start

    host = os.uname().nodename
    me = {"host": host, "pid": os.getpid(), "boot_id": boot_id()}
    start = process_start(os.getpid())
    if start is None or boot_id() is None:
        pytest.skip("needs Linux /proc")
    assert owner_alive({**me, "process_start": start}, host)
    # the same pid, started at another time: the pid was reused, the owner is gone
    assert not owner_alive({**me, "process_start": start + 1}, host)
    assert not owner_alive({**me, "process_start": start, "boot_id": "another boot"}, host)
    assert owner_alive({**me, "host": "elsewhere", "pid": 1}, host)  # cannot be checked: kept
    lock = RunLock(tmp_path)
    lock.path.write_text(json.dumps({**me, "process_start": start + 1}))
    lock.acquire()  # taken over from the reused pid
    content = json.loads(lock.path.read_text())
    assert content["pid"] == os.getpid() and content["process_start"] == start
    with pytest.raises(RunLockedError, match="in use by process"):
        RunLock(tmp_path).acquire()  # the same process, same start: alive
    lock.release()
    assert not lock.path.exists() and not list(tmp_path.glob(".lock*"))  # no temporaries


def test_a_lock_that_is_a_folder_is_refused_naming_it(tmp_path):
    from sphgnn.training.lock import RunLock

    (tmp_path / LOCK_NAME).mkdir()
    with pytest.raises(RunLockedError, match=r"\.lock is a folder, not a lock file"):
        RunLock(tmp_path).acquire()
