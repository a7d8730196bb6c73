"""The training step at fp32 and bf16, and the gather backward paired."""

from __future__ import annotations

import torch

from sphgnn.nn import kernels
from sphgnn.runtime import Config, apply_overrides, load_config
from sphgnn.runtime.precision import native_bf16
from studies.profiling import (
    compile_in_subprocess,
    concurrent_steps,
    paired_settings_times,
    paired_switch_times,
    profile_in_subprocess,
    step_in_subprocess,
)

from .common import CONFIGS, frontier_row, model_config, ms

REFERENCE_SWITCHES = {
    "kernels": "torch",
    "stencil_linear": "composed",
    "gather_backward": "scatter",
    "batch_norm": "native",
}
"""Every :mod:`sphgnn.backend` switch of the training step at its reference path."""


def section_training(repeat: int) -> list[str]:
    """The training step at fp32 and at ``train.precision: bf16`` (autocast, fp32 weights), the
    layout gathers' backward against autograd's scatter and the fused BatchNorm against the native
    one: the synthetic default that
    ``make demo`` and the study train, and the paper's width at {5,2}."""
    rows = [
        ("synthetic default", load_config(CONFIGS / "synthetic.yaml"), max(4, repeat)),
        ("{5,2} width 1.0", model_config(5, 2, 1.0), max(2, repeat // 3)),
    ]
    steps = max(3, repeat // 2)
    has_amx = kernels.stencil_linear_amx_ops(torch.empty(0)) is not None
    native = native_bf16("cpu")  # else autocast emulates bf16: its cells one step each, unpaired
    lines = [
        "## Training step: fp32 and bf16, the gathers' backward, BatchNorm",
        "",
        "Forward (at `train.precision`), multi-scale log loss in fp32, backward, fused Adam on "
        f"fp32 weights, batch 4. fp32 and bf16: each in a fresh process, median of {steps} steps "
        "after one warm-up; bf16 is `torch.autocast` to bfloat16, the matrix products on the "
        "CPU's AMX / AVX-512 BF16 units"
        + ("" if has_amx else " (this CPU has no AMX: the AMX column is empty)")
        + (
            ""
            if native
            else "; this CPU has no native bf16 either (neither AVX-512 BF16 nor AMX): autocast "
            "emulates it, so its bf16 cells are one step each, not paired"
        )
        + ". Gather backward: the layout gathers' gradients (stencils, "
        "pooling, unpooling, packing) summed by one gather of the rows' readers and contiguous "
        "adds up to 64 channels (`sphgnn.backend.gather_backward = 'auto'`, the default) against "
        "autograd's `index_add_` everywhere (`'scatter'`, the reference), alternating in one "
        "process (the rounds "
        "given, two steps each): the median of the rounds' ratios, since a few percent is below "
        "the drift between processes. BatchNorm: NodeBatchNorm's native path "
        "(`sphgnn.backend.batch_norm = 'native'`: `BatchNorm1d`, the add and `relu`) against the "
        "default (`'auto'`: below 64 channels BatchNorm, residual and ReLU fused in one autograd "
        "node), paired the same way. C++ kernels: sphgnn's CPU kernels "
        "(`sphgnn.backend.kernels = 'auto'`, the default: the gather backward's sum of each "
        "row's readers, BatchNorm with its residual and ReLU, max pooling, and the fused stencil "
        "product, forward and backward) against PyTorch operations everywhere (`'torch'`), "
        "paired the same way. Stencils: the mesh convolutions' gather and per-class product in "
        "the one C++ kernel that never makes the `[R, 4 C]` stencil tensor "
        "(`sphgnn.backend.stencil_linear = 'auto'`: up to 128 channels, fp32, on AVX2 or "
        "AVX-512F) against "
        "the gather then the batched product (`'composed'`), the other kernels on in both.",
        "",
        "| model | parameters | fp32 step (ms) | bf16 step (ms) | bf16 / fp32 | rounds "
        "| bf16 / fp32 paired | bf16 AMX / no AMX "
        "| scatter backward (ms) | default backward (ms) | default / scatter "
        "| native BN (ms) | default BN (ms) | default / native "
        "| PyTorch paths (ms) | C++ kernels (ms) | kernels / PyTorch "
        "| composed stencils (ms) | fused stencils (ms) | fused / composed |",
        "|---|" + "---:|" * 19,
    ]
    levers = [
        "Every lever against its reference, paired the same way: the defaults against "
        + ", ".join(f"`{k} = '{v}'`" for k, v in REFERENCE_SWITCHES.items())
        + " (what the step ran before the fused paths). The changes without a switch (the "
        "class products' hand-written backward, the CLIs' allocator) stay in both columns, so "
        "the speed-up is a lower bound of the one since the step was 159 ms (issue 19). "
        f"Scalar kernels: the defaults but the kernels' vector code ({kernels.isa()} here) off "
        "(`sphgnn.backend.kernel_isa = 'scalar'`: the fused stencil product stands aside, the "
        "other kernels run their scalar loops; what a CPU without AVX2 runs), in the same rounds.",
        "",
        "| model | rounds | every switch at its reference (ms) | scalar kernels (ms) "
        "| the defaults (ms) | speed-up | vector kernels / scalar |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, config, rounds in rows:
        times = {}
        for precision in ("fp32", "bf16"):
            run = apply_overrides(
                Config.from_dict(config.to_dict()), [f"train.precision={precision}"]
            )
            count = steps if native or precision == "fp32" else 1  # not `repeat`, the argument
            times[precision] = profile_in_subprocess(run, batch=4, repeat=count)
        paired_bf16 = "—"
        if native:
            pair = paired_settings_times(
                config, {"fp32": {}, "bf16": {}}, rounds, precisions={"bf16": "bf16"}
            )
            paired_bf16 = f"{pair['ratio']:.2f}"
        at_bf16 = apply_overrides(Config.from_dict(config.to_dict()), ["train.precision=bf16"])
        amx = "—"  # without AMX both settings run the same code: nothing to pair
        if has_amx:
            pair = paired_switch_times(at_bf16, "kernel_stencil_linear_amx", (False, True), rounds)
            amx = f"{pair['ratio']:.2f}"
        paired = paired_switch_times(config, "gather_backward", ("scatter", "auto"), rounds)
        norm = paired_switch_times(config, "batch_norm", ("native", "auto"), rounds)
        cpp = paired_switch_times(config, "kernels", ("torch", "auto"), rounds)
        fused = paired_switch_times(config, "stencil_linear", ("composed", "auto"), rounds)
        every = paired_settings_times(
            config,
            {"reference": REFERENCE_SWITCHES, "default": {}, "scalar": {"kernel_isa": "scalar"}},
            rounds,
        )
        fp32, bf16 = times["fp32"]["train"], times["bf16"]["train"]
        lines.append(
            f"| {name} | {times['fp32']['parameters']:,} | {ms(fp32)} | {ms(bf16)} "
            f"| {bf16 / fp32:.2f} | {rounds} | {paired_bf16} | {amx} "
            f"| {ms(paired['median']['scatter'])} "
            f"| {ms(paired['median']['auto'])} | {paired['ratio']:.3f} "
            f"| {ms(norm['median']['native'])} | {ms(norm['median']['auto'])} "
            f"| {norm['ratio']:.3f} | {ms(cpp['median']['torch'])} "
            f"| {ms(cpp['median']['auto'])} | {cpp['ratio']:.3f} "
            f"| {ms(fused['median']['composed'])} | {ms(fused['median']['auto'])} "
            f"| {fused['ratio']:.3f} |"
        )
        vector = every["ratios"]["default"] / every["ratios"]["scalar"]
        levers.append(
            f"| {name} | {rounds} | {ms(every['median']['reference'])} "
            f"| {ms(every['median']['scalar'])} | {ms(every['median']['default'])} "
            f"| {1 / every['ratio']:.2f}x | {vector:.2f} |"
        )
    lines += ["", *levers, ""]
    return lines + _compiled_step(rounds=steps)


def _study_rows() -> list[tuple[str, Config]]:
    """The synthetic default and the 0.33 GFLOP frontier's sphere and best 2-D rows."""
    return [
        ("synthetic default", load_config(CONFIGS / "synthetic.yaml")),
        ("frontier sphere {4,2} w0.29, 128x256", frontier_row("SphereDepth {4,2} (width 0.29)")),
        (
            "frontier equirect 2x2 w0.16, 128x256",
            frontier_row("Equirect circular, 2x2 packed (width 0.16)"),
        ),
    ]


def section_throughput(repeat: int) -> list[str]:
    """One training process on every core against one per core started together on one thread
    each (as ``results.py --train-only --threads 1`` processes share the study)."""
    steps = max(3, repeat // 2)
    cores = torch.get_num_threads()
    lines = [
        "## Training throughput: processes sharing the machine",
        "",
        f"Training throughput of the study's models, batch 4, fp32: one process on {cores} threads "
        f"against {cores} processes started together on one thread each (`scripts/results.py "
        f"--train-only --threads 1`, {cores} times), and one process on one thread alone; "
        f"median of {steps} steps after the first. Throughput: steps per second of all the "
        "processes together, relative to the one process on every thread.",
        "",
        f"| model | {cores} threads (ms) | 1 thread alone (ms) | {cores} x 1 thread, each (ms) "
        "| throughput |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, config in _study_rows():
        whole = step_in_subprocess(config, 4, steps, False)["train"]
        alone = step_in_subprocess(config, 4, steps, False, threads=1)["train"]
        shared = concurrent_steps(config, cores, 1, 4, steps)
        rate = sum(1 / t for t in shared) * whole
        lines.append(
            f"| {name} | {ms(whole)} | {ms(alone)} | {' / '.join(ms(t) for t in shared)} "
            f"| {rate:.2f}x |"
        )
    lines.append("")
    return lines


def _compiled_step(rounds: int) -> list[str]:
    """The training step eager and compiled (``train.compile``: the forward and the loss as one
    ``torch.compile`` function), paired in one fresh process a model: the study's rows and the
    paper width's {5,2} and {6,2} (fewer rounds: seconds a step)."""
    lines = [
        "`train.compile`: `torch.compile` of the forward pass and the loss (inductor, default "
        "mode, `dynamic=False`; the kernels kept as opaque calls; backward compiled with it, "
        "fused Adam as always), batch 4, fp32; eager and compiled steps alternating in one "
        "fresh process, the rounds given of two steps each after one; the ratio is the median "
        "over rounds. *First step*: the first compiled call, the compilation included (from "
        "inductor's on-disk cache where an earlier process compiled the same graph, as in the "
        "runs after the first of a study).",
        "",
        "| model | rounds | eager step (ms) | compiled step (ms) | compiled / eager "
        "| first compiled step (s) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    wide = [
        ("{5,2} width 1.0", model_config(5, 2, 1.0), 3),
        ("{6,2} width 1.0", model_config(6, 2, 1.0), 2),
    ]
    for name, config, count in [(n, c, rounds) for n, c in _study_rows()] + wide:
        pair = compile_in_subprocess(config, count)
        lines.append(
            f"| {name} | {count} | {ms(pair['median']['eager'])} "
            f"| {ms(pair['median']['compiled'])} | {pair['ratio']:.2f} | {pair['first']:.1f} |"
        )
    lines.append("")
    return lines
