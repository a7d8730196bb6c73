"""Time and memory of a model's forward pass and training step (used by scripts/benchmark.py and
scripts/results.py), each in a fresh process (:func:`profile_in_subprocess`,
:func:`memory_in_subprocess`), so that the peak memory is the run's own, with the allocator set as
the CLIs set it unless asked otherwise.

    python scripts/studies/profiling.py '{"config": {...}, "batch": 4, "repeat": 3}'
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from sphgnn import __version__, backend
from sphgnn.cli import keep_freed_memory
from sphgnn.losses import multi_scale_loss
from sphgnn.nn import kernels
from sphgnn.nn.tracing import prepare_to_compile
from sphgnn.runtime import Config, build_model, example_input
from sphgnn.runtime.precision import precision_context


def _rss_kib(field: str, pid: int | str = "self") -> int:
    """A ``/proc/<pid>/status`` memory field (``VmRSS``, ``VmHWM``) in KiB; 0 once the process
    is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            return next(int(line.split()[1]) for line in fh if line.startswith(field + ":"))
    except (OSError, StopIteration):
        return 0


def median_time(fn, repeat: int) -> float:
    """Median wall time of ``repeat`` calls of ``fn``, in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _training_steps(config: Config, batch: int):
    """The model, an input batch and ``step_of(compiled)``: a training step (forward, loss,
    backward, Adam) on random targets, one model and optimizer for every step made; with
    ``compiled`` the forward and the loss run as one ``torch.compile`` function, prepared as
    ``train.compile`` prepares it (:func:`sphgnn.nn.tracing.prepare_to_compile`)."""
    torch.manual_seed(0)
    model = build_model(config)
    x = example_input(config, batch)
    with torch.no_grad():
        shapes = [o.shape for o in model.eval()(x[:1])]
    targets = [torch.rand(batch, *s[1:]) + 0.5 for s in shapes]
    masks = [torch.ones_like(t, dtype=torch.bool) for t in targets]
    optimizer = torch.optim.Adam(model.parameters(), lr=4e-4, fused=True)  # as the Trainer

    def forward_loss(inputs):
        with precision_context("cpu", config.train.precision):
            preds = model(inputs)
        return multi_scale_loss([p.float() for p in preds], targets, masks)

    def step_of(compiled: bool):
        loss_of = forward_loss
        if compiled:  # as the Trainer's train.compile
            prepare_to_compile(model, x)
            loss_of = torch.compile(forward_loss, dynamic=False)

        def train_step():  # as Trainer.train_step, at the config's train.precision
            if not model.training:
                model.train()
            optimizer.zero_grad(set_to_none=True)
            loss_of(x).backward()
            optimizer.step()

        return train_step

    return model, x, step_of


def _training_setup(config: Config, batch: int, compiled: bool = False):
    """The model, an input batch and a training step of :func:`_training_steps`."""
    model, x, step_of = _training_steps(config, batch)
    return model, x, step_of(compiled)


def step_time(config: Config, batch: int = 4, repeat: int = 3, compiled: bool = False) -> dict:
    """The training step's time (s, median of ``repeat`` after the first) and its first call's
    (s: with ``compiled``, the compilation, from inductor's on-disk cache when it has the graph)."""
    _, _, train_step = _training_setup(config, batch, compiled)
    start = time.perf_counter()
    train_step()
    first = time.perf_counter() - start
    return {"train": median_time(train_step, repeat), "first": first}


def paired_compile_times(config: Config, rounds: int = 8, batch: int = 4) -> dict:
    """The training step eager and compiled (``train.compile``), alternating in one process as
    :func:`paired_settings_times` alternates switches: ``{"median": {"eager": s, "compiled":
    s}, "ratio": median over rounds of compiled / eager, "first": the first compiled call (s,
    the compilation included)}``. Run it in a fresh process (:func:`compile_in_subprocess`)."""
    _, _, step_of = _training_steps(config, batch)
    steps = {"eager": step_of(False), "compiled": step_of(True)}
    start = time.perf_counter()
    steps["compiled"]()
    first = time.perf_counter() - start
    steps["eager"]()
    times: dict = {label: [] for label in steps}
    for _ in range(rounds):
        for label, train_step in steps.items():
            train_step()
            start = time.perf_counter()
            train_step()
            train_step()
            times[label].append((time.perf_counter() - start) / 2)
    ratio = statistics.median(c / e for e, c in zip(times["eager"], times["compiled"]))
    median = {label: statistics.median(t) for label, t in times.items()}
    return {"median": median, "ratio": ratio, "first": first}


def paired_switch_times(
    config: Config, switch: str, values: tuple, rounds: int = 8, batch: int = 4
) -> dict:
    """Training-step times (s) of ``config`` under each value of the :mod:`sphgnn.backend`
    switch ``switch``, alternating in one process (round by round, two steps each after one):
    ``{"median": {value: s}, "ratio": median over rounds of values[1] / values[0]}``. Pairing
    the rounds keeps a few-percent effect above the drift between processes."""
    return paired_settings_times(config, {v: {switch: v} for v in values}, rounds, batch)


def paired_settings_times(
    config: Config,
    settings: dict[str, dict],
    rounds: int = 8,
    batch: int = 4,
    precisions: dict[str, str] | None = None,
) -> dict:
    """As :func:`paired_switch_times`, for named sets of :mod:`sphgnn.backend` switches
    (``{label: {switch: value}}``; the ratio is of the second label's time to the first's, and
    ``"ratios"`` holds each label's to the first's), each label at its ``train.precision`` of
    ``precisions`` (default: the config's): one model and one optimizer, so that every label
    meets the same memory and caches."""
    config = Config.from_dict(config.to_dict())  # its train.precision changes label by label
    default = config.train.precision
    _, _, train_step = _training_setup(config, batch)
    train_step()
    times: dict = {label: [] for label in settings}
    for _ in range(rounds):
        for label, values in settings.items():
            config.train.precision = (precisions or {}).get(label, default)
            with backend.switches(**values):
                train_step()
                start = time.perf_counter()
                train_step()
                train_step()
                times[label].append((time.perf_counter() - start) / 2)
    first, second = list(settings)[:2]
    ratios = {
        label: statistics.median(b / a for a, b in zip(times[first], t))
        for label, t in times.items()
    }
    return {
        "median": {label: statistics.median(t) for label, t in times.items()},
        "ratio": ratios[second],
        "ratios": ratios,
    }


def sgemm_gflops(n: int = 2048, repeat: int = 10) -> float:
    """This process's fp32 matrix-multiply rate: the best of ``repeat`` ``torch.mm`` of two n x n
    matrices (the best, not the median: the reference is what the machine can do)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        torch.mm(a, b)
        times.append(time.perf_counter() - start)
    return 2 * n**3 / min(times) / 1e9


def profile_model(config: Config, batch: int = 4, repeat: int = 3, precision: str = "fp32") -> dict:
    """Forward (eval, no grad, at ``precision``) and training-step (forward at the config's
    ``train.precision``, multi-scale log loss, backward, Adam) times in seconds, their
    matrix-product FLOPs, the parameter count and this process's sgemm rate measured just before
    (GFLOP/s)."""
    sgemm = sgemm_gflops()
    model, x, train_step = _training_setup(config, batch)

    def forward():
        model.eval()
        with torch.no_grad(), precision_context("cpu", precision):
            return model(x)

    flops = {}
    for name, fn in (("forward", forward), ("train", train_step)):
        with FlopCounterMode(display=False) as counter:
            fn()
        flops[name] = counter.get_total_flops()
    return {
        "forward": median_time(forward, repeat),
        "train": median_time(train_step, repeat),
        "forward_flops": flops["forward"],
        "train_flops": flops["train"],
        "parameters": sum(p.numel() for p in model.parameters()),
        "batch": batch,
        "sgemm_gflops": sgemm,
    }


INFERENCE_VARIANTS = ("fp32", "fp32, no chunks", "bf16 autocast", "bf16 weights", "ONNX Runtime")
"""Ways to run a forward pass: the default, each layer's stencils gathered whole before one
product (``sphgnn.backend.chunk_rows = 0``), ``--precision bf16``, the model and input cast to
bfloat16, and the exported file through onnxruntime."""


def inference_model(config: Config, variant: str, onnx_path: str | None = None):
    """``variant``'s forward pass ``x -> outputs`` of the model built by seed 0 from ``config``
    (the same random weights in every process; ``onnx_path``: its export, for ONNX Runtime)."""
    torch.manual_seed(0)
    model = build_model(config).eval()
    if variant == "fp32":
        return model
    if variant == "fp32, no chunks":

        def unchunked(x):
            with backend.switches(chunk_rows=0):
                return model(x)

        return unchunked
    if variant == "bf16 autocast":

        def autocast(x):
            with precision_context("cpu", "bf16"):
                return model(x)

        return autocast
    if variant == "bf16 weights":
        model = model.to(torch.bfloat16)
        return lambda x: model(x.to(torch.bfloat16))
    if variant == "ONNX Runtime":
        from sphgnn.runtime.onnx import OnnxModel

        return OnnxModel(onnx_path)
    raise ValueError(f"variant must be one of {INFERENCE_VARIANTS}, got {variant!r}")


def inference_time(
    config: Config, batch: int, repeat: int, variant: str, onnx_path: str | None = None
) -> dict:
    """Median time (s) of ``repeat`` no-grad forward passes of ``variant`` after a warm-up."""
    forward = inference_model(config, variant, onnx_path)
    x = example_input(config, batch)
    with torch.no_grad():
        forward(x)
        return {"forward": median_time(lambda: forward(x), repeat)}


def training_memory(config: Config, batch: int) -> dict:
    """One training step in this process (run it fresh): the peak resident memory of the whole
    process (``VmHWM``, MiB) and its resident memory once the model, optimizer and input exist."""
    _, _, train_step = _training_setup(config, batch)
    setup = _rss_kib("VmRSS")
    train_step()
    return {"peak_mib": _rss_kib("VmHWM") / 1024, "setup_mib": setup / 1024}


def machine_description() -> str:
    """CPU model, cores, memory and the versions that matter, for benchmark and results reports."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            first = fh.read().split("\n\n")[0]  # the first processor's lines
        lines = (line.partition(":") for line in first.splitlines())
        info = {key.strip(): value.strip() for key, _, value in lines}
        cpu = info["model name"]
        if "cpu family" in info:  # "AMD EPYC" alone does not say which
            cpu += f" (family {info['cpu family']}, model {info.get('model', '?')})"
    except (OSError, KeyError):
        pass
    try:
        mem = f", {os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB RAM"
    except (ValueError, OSError, AttributeError):
        mem = ""
    isa = kernels.isa()
    return (
        f"{cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}, "
        f"torch {torch.__version__}, "
        f"numpy {np.__version__}, OpenCV {cv2.__version__}, sphgnn {__version__}"
        + (f"; sphgnn's kernels on {isa}" if isa else "; sphgnn's kernels not built")
    )


def _run_worker(request: dict, limit_gib: float | None = None) -> dict:
    """This file as a fresh process on ``request``. With ``limit_gib`` a watchdog stops it once its
    resident memory passes ``limit_gib`` (its address space is also capped 3 GiB above, as a
    backstop), and that returns ``{"out_of_memory": True}``."""

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (int((limit_gib + 3) * 2**30),) * 2)

    over = False
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [sys.executable, __file__, json.dumps(request)],
            stdout=out,
            stderr=err,
            text=True,
            preexec_fn=cap if limit_gib else None,
        )
        while proc.poll() is None:
            if limit_gib and _rss_kib("VmRSS", proc.pid) > limit_gib * 2**20:
                proc.kill()
                proc.wait()
                over = True
                break
            time.sleep(0.05)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if limit_gib and (over or (proc.returncode and _OUT_OF_MEMORY in stdout)):
        return {"out_of_memory": True, "limit_gib": limit_gib}
    if proc.returncode:
        raise RuntimeError(f"profiling worker failed ({proc.returncode}):\n{stderr[-3000:]}")
    return json.loads(stdout.splitlines()[-1])


def profile_in_subprocess(
    config: Config,
    batch: int = 4,
    repeat: int = 3,
    precision: str = "fp32",
    allocator: str = "keep",
) -> dict:
    """:func:`profile_model` in a fresh Python process (this file run as a script). ``allocator``:
    ``"keep"`` (what the CLIs set, :func:`sphgnn.cli.keep_freed_memory`) or ``"system"``."""
    request = {"config": config.to_dict(), "batch": batch, "repeat": repeat, "precision": precision}
    return _run_worker({**request, "allocator": allocator})


def step_in_subprocess(
    config: Config, batch: int, repeat: int, compiled: bool, threads: int | None = None
) -> dict:
    """:func:`step_time` in a fresh process (the allocator as the CLIs set it; ``threads``:
    its torch threads, else torch's default)."""
    request = {"config": config.to_dict(), "batch": batch, "repeat": repeat, "compiled": compiled}
    return _run_worker({**request, "threads": threads})


def compile_in_subprocess(config: Config, rounds: int, batch: int = 4) -> dict:
    """:func:`paired_compile_times` in a fresh process (the allocator as the CLIs set it)."""
    return _run_worker({"config": config.to_dict(), "batch": batch, "compile_rounds": rounds})


def concurrent_steps(config: Config, processes: int, threads: int, batch: int, repeat: int):
    """:func:`step_time` in ``processes`` fresh processes started together, ``threads`` torch
    threads each: their training-step times (s), as study processes sharing the machine see
    them."""
    with concurrent.futures.ThreadPoolExecutor(processes) as pool:
        jobs = [
            pool.submit(step_in_subprocess, config, batch, repeat, False, threads)
            for _ in range(processes)
        ]
        return [job.result()["train"] for job in jobs]


def inference_in_subprocess(
    config: Config, batch: int, repeat: int, variant: str, onnx_path: str | None = None
) -> dict:
    """:func:`inference_time` in a fresh process (the allocator as the CLIs set it)."""
    request = {"config": config.to_dict(), "batch": batch, "repeat": repeat}
    return _run_worker({**request, "inference": variant, "onnx_path": onnx_path})


def memory_in_subprocess(
    config: Config, batch: int, limit_gib: float, allocator: str = "keep"
) -> dict:
    """:func:`training_memory` in a fresh process stopped once its resident memory passes
    ``limit_gib`` (then ``{"out_of_memory": True}``)."""
    request = {"config": config.to_dict(), "batch": batch, "memory": True, "allocator": allocator}
    return _run_worker(request, limit_gib=limit_gib)


_OUT_OF_MEMORY = "OUT_OF_MEMORY"

__all__ = [
    "compile_in_subprocess",
    "concurrent_steps",
    "machine_description",
    "paired_compile_times",
    "paired_settings_times",
    "paired_switch_times",
    "median_time",
    "INFERENCE_VARIANTS",
    "inference_in_subprocess",
    "inference_model",
    "inference_time",
    "memory_in_subprocess",
    "profile_in_subprocess",
    "profile_model",
    "sgemm_gflops",
    "step_in_subprocess",
    "step_time",
    "training_memory",
]


if __name__ == "__main__":
    request = json.loads(sys.argv[1])
    if request.get("allocator", "keep") == "keep":
        keep_freed_memory()
    if request.get("threads"):
        torch.set_num_threads(request["threads"])
    config = Config.from_dict(request["config"])
    try:
        if request.get("memory"):
            result = training_memory(config, request["batch"])
        elif "compile_rounds" in request:
            result = paired_compile_times(config, request["compile_rounds"], request["batch"])
        elif "compiled" in request:
            result = step_time(config, request["batch"], request["repeat"], request["compiled"])
        elif request.get("inference"):
            args = request["batch"], request["repeat"], request["inference"], request["onnx_path"]
            result = inference_time(config, *args)
        else:
            args = request["batch"], request["repeat"], request.get("precision", "fp32")
            result = profile_model(config, *args)
    except (MemoryError, RuntimeError) as exc:
        if isinstance(exc, RuntimeError) and "allocate" not in str(exc):
            raise
        print(_OUT_OF_MEMORY)
        sys.exit(3)
    print(json.dumps(result))
