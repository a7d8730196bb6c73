"""Speed and memory of sphgnn, written as markdown (docs/benchmarks.md is produced by this script).

python scripts/benchmark.py                                # all sections, to stdout
python scripts/benchmark.py --output docs/benchmarks.md    # what the docs show
python scripts/benchmark.py --sections geometry --repeat 20
python scripts/benchmark.py --device cuda --output docs/benchmarks-gpu.md   # on a GPU
"""

from __future__ import annotations

import ctypes
import datetime as dt
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode
from torch_geometric.data import Batch

from sphgnn import graph, mesh, sampling
from sphgnn._io import atomic_write_bytes
from sphgnn.cli import command_parser, error_boundary, keep_freed_memory
from sphgnn.losses import multi_scale_loss
from sphgnn.nn import (
    GroupedLayout,
    MeshConv,
    MeshPool,
    OrientedMeshConv,
    build_stencil,
    stencil_index,
)
from sphgnn.runtime import Config, apply_overrides, build_model, example_input, load_config
from studies.profiling import (
    INFERENCE_VARIANTS,
    inference_in_subprocess,
    inference_model,
    machine_description,
    median_time,
    memory_in_subprocess,
    paired_switch_times,
    profile_in_subprocess,
    sgemm_gflops,
)


def once(fn: Callable[[], object]) -> float:
    """Seconds taken by one call of ``fn``."""
    return median_time(fn, 1)


def ms(seconds: float) -> str:
    """Seconds as milliseconds with one decimal, for the tables."""
    return f"{seconds * 1e3:.1f}"


def clear_geometry_caches() -> None:
    """Clear the mesh, graph and sampling caches, so that the next call builds from scratch."""
    for cached in (mesh._native, mesh._get_level, graph._level_tensors):
        cached.cache_clear()
    for name in dir(sampling):
        fn = getattr(sampling, name)
        if hasattr(fn, "cache_clear"):
            fn.cache_clear()


def section_geometry(repeat: int) -> list[str]:
    """Markdown lines of the geometry section: hierarchy build times, panorama <-> sphere maps."""
    lines = ["## Geometry", ""]
    lines += [
        "Icosphere hierarchy, cold (caches cleared): building every level up to `l` as numpy "
        "arrays",
        "(`mesh.get_level`), then `SphereHierarchy(l)` from those (tensors and cluster maps).",
        "",
        "| level | faces | levels 0..l (ms) | SphereHierarchy(l) after that (ms) |",
        "|---:|---:|---:|---:|",
    ]
    for level in range(9):
        clear_geometry_caches()
        t_mesh = once(lambda: [mesh.get_level(lv) for lv in range(level + 1)])
        t_graph = once(lambda: graph.SphereHierarchy(level))
        lines.append(f"| {level} | {mesh.num_faces(level):,} | {ms(t_mesh)} | {ms(t_graph)} |")

    height, width, level = 512, 1024, 8
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 10, (height, width)).astype(np.float32)
    clear_geometry_caches()
    mesh.get_level(level)  # the mesh itself is timed above
    rows = [
        (
            "equirect -> sphere, RGB uint8, bilinear",
            lambda: sampling.equirect_to_sphere(rgb, level),
        ),
        (
            "equirect -> sphere, depth float32, nearest",
            lambda: sampling.equirect_to_sphere(depth, level, mode="nearest"),
        ),
    ]
    values = sampling.equirect_to_sphere(rgb, level)
    rows += [
        (
            "sphere -> equirect, RGB, nearest",
            lambda: sampling.sphere_to_equirect(values, height, width),
        ),
        (
            "sphere -> equirect, RGB, smooth",
            lambda: sampling.sphere_to_equirect(values, height, width, mode="smooth"),
        ),
    ]
    clear_geometry_caches()
    mesh.get_level(level)
    lines += [
        "",
        f"Panorama {height}x{width} <-> level {level} ({mesh.num_faces(level):,} faces). "
        "First call builds",
        f"and caches the maps for (level, H, W); cached is the median of {repeat} calls.",
        "",
        "| operation | first call (ms) | cached (ms) |",
        "|---|---:|---:|",
    ]
    for name, fn in rows:
        first = once(fn)
        lines.append(f"| {name} | {ms(first)} | {ms(median_time(fn, repeat))} |")
    roundtrip = median_time(
        lambda: sampling.sphere_to_equirect(sampling.equirect_to_sphere(rgb, level), height, width),
        repeat,
    )
    lines += [
        "",
        f"Round trip RGB (bilinear there, nearest back), cached: **{ms(roundtrip)} ms**.",
        "",
    ]
    return lines


def count_flops(fn: Callable[[], object]) -> int:
    """Floating-point operations of one call of ``fn``, as ``FlopCounterMode`` counts them."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def section_layers(repeat: int) -> list[str]:
    """Markdown lines of the layers section: convolutions, pooling and the whole SphereDepthUNet."""
    torch.manual_seed(0)
    batch, channels = 4, 64
    peak = sgemm_gflops()
    lines = [
        "## Layers",
        "",
        f"Batch {batch}, {channels} -> {channels} channels, float32, {torch.get_num_threads()} "
        f"threads; median of {repeat} calls. Reference: gather the 3 neighbours, concatenate with "
        "the node, one Linear. Conv2d:",
        "a 2x2 kernel (the same 4 taps) on an image with as many pixels as the level has faces. "
        "The",
        "machine's measured fp32 matrix-multiply throughput (2048^3 torch.mm): "
        f"**{peak:.0f} GFLOP/s**.",
        "",
        "| level | faces | layer | forward (ms) | forward+backward (ms) | vs reference (f+b) |",
        "|---:|---:|---|---:|---:|---:|",
    ]
    for level in (5, 6):
        g = graph.sphere_graph(level)
        num = g.num_nodes
        conv = MeshConv(channels, channels)
        lin = torch.nn.Linear(4 * channels, channels)
        x = torch.randn(batch, num, channels, requires_grad=True)
        gi = stencil_index(g.nbr)
        oriented = OrientedMeshConv(channels, channels)
        grouped = build_stencil(g.nbr, g.orientation)
        layout = GroupedLayout(g.nbr, g.orientation)
        layout_stencil = layout.stencil(batch)
        rows = layout.pack(x.detach()).requires_grad_()
        big = Batch.from_data_list([g] * batch)
        x_flat = x.detach().reshape(-1, channels).requires_grad_()
        nbr = g.nbr
        side = {5: (128, 160), 6: (256, 320)}[level]
        conv2d = torch.nn.Conv2d(
            channels, channels, 2
        )  # input padded by one: output has `num` pixels
        img = torch.randn(batch, channels, side[0] + 1, side[1] + 1, requires_grad=True)
        assert side[0] * side[1] == num
        variants = {
            "reference": (
                lambda: lin(torch.cat([x] + [x.index_select(1, nbr[:, k]) for k in range(3)], -1)),
                x,
            ),
            "MeshConv fast (nbr)": (lambda: conv(x, stencil=gi), x),
            "OrientedMeshConv fast (grouped stencil)": (lambda: oriented(x, stencil=grouped), x),
            "OrientedMeshConv on a GroupedLayout": (
                lambda: oriented(rows, stencil=layout_stencil),
                rows,
            ),
            "MeshConv generic (edge_index)": (
                lambda: conv(x_flat, big.edge_index, big.edge_type),
                x_flat,
            ),
            "Conv2d 2x2": (lambda: conv2d(img), img),
        }
        results = {}
        for name, (fn, _) in variants.items():
            with torch.no_grad():
                t_fwd = median_time(fn, repeat)
            t_fb = median_time(lambda: fn().sum().backward(), repeat)
            results[name] = (t_fwd, t_fb)
        ref = results["reference"][1]
        for name, (t_fwd, t_fb) in results.items():
            lines.append(
                f"| {level} | {num:,} | {name} | {ms(t_fwd)} | {ms(t_fb)} | {t_fb / ref:.2f}x |"
            )

    lines += [
        "",
        "Pooling (max over the 4 children), batch 4, 64 channels, forward+backward:",
        "",
        "| level | reshape (ms) | torch_scatter with a cluster vector (ms) |",
        "|---:|---:|---:|",
    ]
    pool = MeshPool("max")
    for level in (5, 6):
        num = mesh.num_faces(level)
        x = torch.randn(batch * num, channels, requires_grad=True)
        cluster = torch.arange(batch * num) // 4
        t_reshape = median_time(lambda: pool(x).sum().backward(), repeat)
        t_scatter = median_time(lambda: pool(x, cluster, batch * num // 4).sum().backward(), repeat)
        lines.append(f"| {level} | {ms(t_reshape)} | {ms(t_scatter)} |")

    lines.append("")
    return lines


def model_config(mr: int, tr: int = 2, width: float = 1.0, checkpointing: bool = False) -> Config:
    """The default config at ``{mr, tr}``, ``width``, 5 pools, and the panorama size of Table 1."""
    height = 2 ** (mr + tr + 1)  # Table 1: SR = MR + TR has a 2^(SR+1)-row panorama
    return load_config(
        None,
        [
            f"model.mr={mr}",
            f"model.tr={tr}",
            f"model.width={width}",
            "model.num_pools=5",
            f"model.activation_checkpointing={checkpointing}",
            f"data.height={height}",
            f"data.width={2 * height}",
        ],
    )


MATMUL_OPS = ("aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm")
GATHER_OPS = ("aten::index_select",)


def time_shares(model: torch.nn.Module, x: torch.Tensor) -> dict[str, float]:
    """Self CPU time (s) of one no-grad forward by kind: matrix products, gathers, the rest."""
    from torch.profiler import ProfilerActivity, profile

    with torch.no_grad():
        model(x)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            model(x)
    shares = {"matmul": 0.0, "gather": 0.0, "other": 0.0}
    for event in prof.key_averages():
        kind = (
            "matmul"
            if event.key in MATMUL_OPS
            else "gather"
            if event.key in GATHER_OPS
            else "other"
        )
        shares[kind] += event.self_cpu_time_total / 1e6
    return shares


def section_model(repeat: int) -> list[str]:
    """The whole SphereDepthUNet against the machine's sgemm: forward and training step in fresh
    processes, with the allocator as the CLIs set it and as glibc leaves it, and where the time
    of a forward pass goes."""
    peak = sgemm_gflops()
    default = model_config(5, 2, 1.0).model
    params = sum(p.numel() for p in build_model(model_config(5, 2, 1.0)).parameters())
    lines = [
        "## SphereDepthUNet against the machine",
        "",
        f"The default model (`{default.kernel}` kernel, `{default.labelling}` labelling) at width "
        f"1.0 (the paper's channels), TR 2: **{params:,}** parameters. Reference: fp32 sgemm, "
        f"the best of 10 2048^3 `torch.mm` on {torch.get_num_threads()} threads, measured in each "
        f"row's own process just before it (here, at the start: **{peak:.0f} GFLOP/s**; it "
        "varies by run on this shared machine, so each row is put against its own). Forward: eval "
        "mode, no grad, batch `B`. Training step: forward, multi-scale log loss, backward, fused "
        "Adam. GFLOP/s: the matrix-product FLOPs (`torch.utils.flop_counter`) over the measured "
        "time; % is of the row's sgemm rate. Each row "
        "runs in a fresh process, median of "
        f"{max(2, repeat // 3)} calls after one warm-up; *keep*: the allocator as the CLIs set it "
        "(`sphgnn.cli.keep_freed_memory`: freed memory reused, not unmapped), *system*: glibc's "
        "default (`SPHGNN_ALLOCATOR=system`).",
        "",
        "| MR,TR | width | B | forward (ms) | GFLOP/s | % sgemm | train step (ms) | GFLOP/s "
        "| % sgemm | sgemm GFLOP/s | forward, system (ms) | train, system (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for mr in (5, 6):
        for width in (0.25, 1.0):
            for batch in (1, 4):
                config = model_config(mr, 2, width)
                keep = profile_in_subprocess(config, batch=batch, repeat=max(2, repeat // 3))
                system = profile_in_subprocess(
                    config, batch=batch, repeat=max(2, repeat // 3), allocator="system"
                )
                fwd = keep["forward_flops"] / keep["forward"] / 1e9
                train = keep["train_flops"] / keep["train"] / 1e9
                reference = keep["sgemm_gflops"]  # the row's own process, just before
                lines.append(
                    f"| {mr},2 | {width} | {batch} | {ms(keep['forward'])} | {fwd:.0f} "
                    f"| {100 * fwd / reference:.0f}% | {ms(keep['train'])} | {train:.0f} "
                    f"| {100 * train / reference:.0f}% | {reference:.0f} | {ms(system['forward'])} "
                    f"| {ms(system['train'])} |"
                )
    lines += [
        "",
        "Where the time of one forward pass goes (width 1.0, `torch.profiler` self time, this "
        "process): matrix products (`mm`/`bmm`), the neighbour and pooling gathers "
        "(`index_select`), and everything else (BatchNorm, ReLU, concatenation, max pooling, "
        "softplus); the products' own rate is their FLOPs over their time, against this "
        "process's sgemm.",
        "",
        "| MR,TR | B | products | gathers | other | products' own GFLOP/s | % sgemm |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for mr in (5, 6):
        for batch in (1, 4):
            config = model_config(mr, 2, 1.0)
            model = build_model(config).eval()
            x = example_input(config, batch)
            reference = sgemm_gflops()
            shares = time_shares(model, x)
            total = sum(shares.values())
            with torch.no_grad():
                flops = count_flops(lambda: model(x))
            rate = flops / shares["matmul"] / 1e9
            lines.append(
                f"| {mr},2 | {batch} | {100 * shares['matmul'] / total:.0f}% "
                f"| {100 * shares['gather'] / total:.0f}% | {100 * shares['other'] / total:.0f}% "
                f"| {rate:.0f} | {100 * rate / reference:.0f}% |"
            )
    lines.append("")
    return lines


CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def section_training(repeat: int) -> list[str]:
    """The training step at fp32 and at ``train.precision: bf16`` (autocast, fp32 weights), and
    the layout gathers' backward against autograd's scatter: the synthetic default that
    ``make demo`` and the study train, and the paper's width at {5,2}."""
    rows = [
        ("synthetic default", load_config(CONFIGS / "synthetic.yaml"), max(4, repeat)),
        ("{5,2} width 1.0", model_config(5, 2, 1.0), max(2, repeat // 3)),
    ]
    steps = max(3, repeat // 2)
    lines = [
        "## Training step: fp32 and bf16, the gathers' backward",
        "",
        "Forward (at `train.precision`), multi-scale log loss in fp32, backward, fused Adam on "
        f"fp32 weights, batch 4. fp32 and bf16: each in a fresh process, median of {steps} steps "
        "after one warm-up; bf16 is `torch.autocast` to bfloat16, the matrix products on the "
        "CPU's AMX / AVX-512 BF16 units. Gather backward: the layout gathers' gradients (stencils, "
        "pooling, unpooling, packing) summed by one gather of the rows' readers and contiguous "
        "adds up to 64 channels (`sphgnn.backend.gather_backward = 'auto'`, the default) against "
        "autograd's `index_add_` everywhere (`'scatter'`, the reference), alternating in one "
        "process (the rounds "
        "given, two steps each): the median of the rounds' ratios, since a few percent is below "
        "the drift between processes.",
        "",
        "| model | parameters | fp32 step (ms) | bf16 step (ms) | bf16 / fp32 | rounds "
        "| scatter backward (ms) | default backward (ms) | default / scatter |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, config, rounds in rows:
        times = {}
        for precision in ("fp32", "bf16"):
            run = apply_overrides(
                Config.from_dict(config.to_dict()), [f"train.precision={precision}"]
            )
            times[precision] = profile_in_subprocess(run, batch=4, repeat=steps)
        paired = paired_switch_times(config, "gather_backward", ("scatter", "auto"), rounds)
        fp32, bf16 = times["fp32"]["train"], times["bf16"]["train"]
        lines.append(
            f"| {name} | {times['fp32']['parameters']:,} | {ms(fp32)} | {ms(bf16)} "
            f"| {bf16 / fp32:.2f} | {rounds} | {ms(paired['median']['scatter'])} "
            f"| {ms(paired['median']['auto'])} | {paired['ratio']:.3f} |"
        )
    lines.append("")
    return lines


MEMORY_LIMIT_GIB = 20.0
"""The resident-memory budget of each memory row: what the 24 GB of the documented machine leave
to one process next to this one and the system, with headroom."""


def release_free_memory() -> None:
    """Hand this process's free heap back to the system (``malloc_trim``), so that the memory rows'
    processes have the machine (this process keeps freed memory otherwise, as the CLIs do)."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def section_memory(repeat: int) -> list[str]:
    """Training memory: one step in a fresh process per row, peak resident memory in all."""
    del repeat  # one step per row: the peak is the measurement
    lines = [
        "## Training memory",
        "",
        "One training step (batch `B`, width 1.0, fp32) in a fresh process per row: the peak "
        "resident memory of the whole process (`VmHWM`: Python, torch, the model, Adam's state, "
        "activations, gradients), and its resident memory once the model, optimizer and input "
        "exist. The allocator is the CLIs' (*keep*) unless marked. A watchdog stops a process "
        f"whose resident memory passes {MEMORY_LIMIT_GIB:g} GiB (what the machine's 24 leave "
        "beside this process and the system); such a row says so.",
        "",
        "| MR,TR | B | activation checkpointing | peak (MiB) | after setup (MiB) |",
        "|---|---:|---|---:|---:|",
    ]
    fits = []
    rows = [(mr, b, ckpt, "keep") for mr in (5, 6, 7) for b in (1, 4) for ckpt in (False, True)]
    rows.append((6, 4, False, "system"))
    for mr, batch, ckpt, allocator in rows:
        release_free_memory()
        r = memory_in_subprocess(
            model_config(mr, 2, 1.0, ckpt), batch, MEMORY_LIMIT_GIB, allocator=allocator
        )
        label = ("yes" if ckpt else "no") + (" (system allocator)" if allocator != "keep" else "")
        if r.get("out_of_memory"):
            lines.append(f"| {mr},2 | {batch} | {label} | > {MEMORY_LIMIT_GIB * 1024:.0f} | |")
            continue
        if allocator == "keep":
            fits.append((mr, batch, ckpt, r["peak_mib"]))
        lines.append(f"| {mr},2 | {batch} | {label} | {r['peak_mib']:.0f} | {r['setup_mib']:.0f} |")
    mr, batch, ckpt, peak = max(fits, key=lambda f: (f[0], f[1], -f[3]))
    lines += [
        "",
        f"Largest setting measured that trains within {MEMORY_LIMIT_GIB:g} GiB: **{{{mr},2}} at "
        f"batch {batch}**, {peak / 1024:.1f} GiB "
        f"({'with' if ckpt else 'without'} activation checkpointing).",
        "",
    ]
    return lines


def section_peers(repeat: int) -> list[str]:
    """SphereDepth beside the ResNet-50 encoder-decoder of HoHoNet / BiFuse, in one process."""
    from studies.peers import ResNet50EncoderDecoder, encoder_parameters

    peak = sgemm_gflops()
    torch.manual_seed(0)
    peer = ResNet50EncoderDecoder().eval()
    source = " (torchvision)" if peer.torchvision else ""
    pano = torch.randn(1, 3, 512, 1024)
    models = {
        f"ResNet-50 encoder-decoder{source}, 512x1024": (peer, pano),
        f"its ResNet-50 encoder alone{source}, 512x1024": (peer.encode, pano),
    }
    for mr in (6, 5):
        config = model_config(mr, 2, 1.0)
        models[f"SphereDepth {{{mr},2}}, width 1.0, {config.data.height}x{config.data.width}"] = (
            build_model(config).eval(),
            example_input(config, 1),
        )
    flops, times = {}, {name: [] for name in models}
    with torch.no_grad():
        for name, (model, x) in models.items():
            flops[name] = count_flops(lambda model=model, x=x: model(x))
            model(x)  # warm-up
        for _ in range(max(3, repeat // 2)):  # interleaved, so drift hits every model alike
            for name, (model, x) in models.items():
                times[name].append(once(lambda model=model, x=x: model(x)))
    reference = statistics.median(next(iter(times.values())))
    lines = [
        "## Beside the peers' backbone",
        "",
        "Forward pass, batch 1, fp32, eval, no grad, random weights, one process, the models "
        f"interleaved ({max(3, repeat // 2)} rounds, median). The peer is the ResNet-50 "
        "encoder (the backbone of HoHoNet and BiFuse; torchvision's when installed, else the same "
        "network, `scripts/studies/peers.py`) with a plain UNet decoder to full resolution. FLOPs: "
        "every convolution and matrix product (`torch.utils.flop_counter`). sgemm: "
        f"{peak:.0f} GFLOP/s.",
        "",
        "| model | parameters | GFLOP | forward (ms) | GFLOP/s | time vs the encoder-decoder |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, (model, _) in models.items():
        t = statistics.median(times[name])
        if model == peer.encode:
            params = encoder_parameters(peer)
        else:
            params = sum(p.numel() for p in model.parameters())
        lines.append(
            f"| {name} | {params:,} | {flops[name] / 1e9:.1f} | {ms(t)} "
            f"| {flops[name] / t / 1e9:.0f} | {t / reference:.2f}x |"
        )
    lines.append("")
    return lines


def section_inference(repeat: int) -> list[str]:
    """The inference levers at batch 1 against fp32, each in a fresh process."""
    import tempfile
    from pathlib import Path

    from sphgnn.runtime.onnx import export_onnx

    calls = max(3, repeat // 2)
    lines = [
        "## Inference levers",
        "",
        "Batch 1, width 1.0, random weights (seed 0), eval, no grad; each variant in a fresh "
        f"process, median of {calls} calls after a warm-up. *fp32*: the default, which gathers "
        "and multiplies 1024 rows at a time when there is no autograd; *no chunks*: each layer's "
        "stencils gathered whole before one product (`sphgnn.backend.chunk_rows = 0`, the path "
        "of training); *bf16 autocast*: `--precision bf16` of predict and evaluate; *bf16 "
        "weights*: the model and input cast to bfloat16; *ONNX Runtime*: `sphgnn-export`'s file "
        "(fp32) run by onnxruntime, as `--checkpoint model.onnx` does. Difference: the largest "
        "absolute difference from fp32 over every output, relative to the largest fp32 output.",
        "",
        "| MR,TR | variant | forward (ms) | vs fp32 | difference |",
        "|---|---|---:|---:|---:|",
    ]
    for mr in (5, 6):
        config = model_config(mr, 2, 1.0)
        x = example_input(config, 1)
        with tempfile.TemporaryDirectory() as tmp:
            onnx_path = Path(tmp) / "model.onnx"
            variants = list(INFERENCE_VARIANTS)
            try:
                export_onnx(inference_model(config, "fp32"), config, onnx_path, check=False)
            except ImportError:  # onnx / onnxruntime not installed: pip install sphgnn[onnx]
                variants.remove("ONNX Runtime")
            with torch.no_grad():
                expect = inference_model(config, "fp32")(x)
                scale = max(float(e.abs().max()) for e in expect)
                results = {}
                for variant in variants:
                    got = inference_model(config, variant, str(onnx_path))(x)
                    error = max(float((g.float() - e).abs().max()) for g, e in zip(got, expect))
                    timing = inference_in_subprocess(config, 1, calls, variant, str(onnx_path))
                    results[variant] = (timing["forward"], error / scale)
        reference = results["fp32"][0]
        for variant, (t, error) in results.items():
            lines.append(f"| {mr},2 | {variant} | {ms(t)} | {t / reference:.2f}x | {error:.1e} |")
    lines.append("")
    return lines


PAPER_TABLE_4 = {(5, 1): "~60 ms, ~3.8 GB", (5, 2): "~80 ms, ~4.2 GB", (6, 1): "~240 ms, ~14 GB"}
"""The paper's Table 4 (360D, training): time and GPU memory per setting."""


def section_device(
    repeat: int, device: str = "cuda", configs: list[Config] | None = None, batch: int = 4
) -> list[str]:
    """Forward and training step on an accelerator (fp32 and AMP bf16 / fp16), with the peak
    memory, beside the paper's Table 4; run it with ``--device cuda`` on a GPU. ``configs``:
    default {5,1}, {5,2}, {6,1}, {6,2} at width 1.0."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("the device section needs a CUDA GPU (--device cuda); none is visible")
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else machine_description()

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    def timed(fn: Callable[[], object]) -> float:
        fn()
        sync()
        times = []
        for _ in range(max(3, repeat)):
            start = time.perf_counter()
            fn()
            sync()  # only here, around the measured call: nothing inside it waits for the host
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    lines = [
        f"## On {name}",
        "",
        f"Batch {batch} (the paper's 4), median of {max(3, repeat)} calls after a warm-up; "
        "forward in eval mode without grad; training step: forward, multi-scale log loss, "
        "backward, fused Adam, under `torch.autocast` for bf16 / fp16 (with a gradient scaler "
        "for fp16). Peak memory: `torch.cuda.max_memory_allocated` over the training steps.",
        "",
        "| MR,TR | width | precision | forward (ms) | train step (ms) | peak memory (GiB) "
        "| paper, Table 4 |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    if configs is None:
        configs = [model_config(mr, tr, 1.0) for mr, tr in ((5, 1), (5, 2), (6, 1), (6, 2))]
    for config in configs:
        mr, tr = config.model.mr, config.model.tr
        for precision, dtype in (("fp32", None), ("bf16", torch.bfloat16), ("fp16", torch.float16)):
            torch.manual_seed(0)
            model = build_model(config).to(dev)
            x = example_input(config, batch).to(dev)
            with torch.no_grad():
                shapes = [o.shape for o in model.eval()(x[:1])]
            targets = [torch.rand(batch, *s[1:], device=dev) + 0.5 for s in shapes]
            masks = [torch.ones_like(t, dtype=torch.bool) for t in targets]
            optimizer = torch.optim.Adam(model.parameters(), lr=4e-4, fused=True)
            scaler = torch.amp.GradScaler(dev.type, enabled=dtype is torch.float16)
            autocast = {"device_type": dev.type, "dtype": dtype, "enabled": dtype is not None}

            def forward(model=model, x=x, autocast=autocast):
                model.eval()
                with torch.no_grad(), torch.autocast(**autocast):
                    return model(x)

            def train_step(
                model=model,
                x=x,
                autocast=autocast,
                optimizer=optimizer,
                scaler=scaler,
                targets=targets,
                masks=masks,
            ):
                model.train()
                optimizer.zero_grad(set_to_none=True)
                with torch.autocast(**autocast):
                    preds = model(x)
                loss = multi_scale_loss([p.float() for p in preds], targets, masks)
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()

            t_fwd = timed(forward)
            if dev.type == "cuda":
                torch.cuda.reset_peak_memory_stats(dev)
            t_train = timed(train_step)
            peak = "n/a"  # CUDA's allocator statistics only
            if dev.type == "cuda":
                peak = f"{torch.cuda.max_memory_allocated(dev) / 2**30:.2f}"
            lines.append(
                f"| {mr},{tr} | {config.model.width} | {precision} | {ms(t_fwd)} "
                f"| {ms(t_train)} | {peak} "
                f"| {PAPER_TABLE_4.get((mr, tr), '') if precision == 'fp32' else ''} |"
            )
            del model, optimizer
    lines.append("")
    return lines


def section_data(repeat: int) -> list[str]:
    """Markdown lines of the data section: synthetic rendering and the loading pipeline's rate."""
    import tempfile

    from sphgnn.data import SyntheticPanoramas, ToSphere, render_panorama
    from sphgnn.data.transforms import training_transforms

    lines = ["## Data", ""]
    count = max(4, repeat)
    for h, w in ((256, 512), (512, 1024)):
        t = statistics.median(once(lambda i=i: render_panorama(0, i, h, w)) for i in range(count))
        lines.append(
            f"Synthetic render {h}x{w}: **{ms(t)} ms** per panorama "
            f"(median of {count} scenes, one process)."
        )
    lines += [
        "",
        "Full loading pipeline in one process (render or read the cached `.npz`, "
        "random yaw + flip + colour",
        "jitter, sample to the sphere at SR = MR + TR with targets for output stages 0..3), "
        "samples per second:",
        "",
        "| MR,TR | panorama | render each time | from the on-disk cache "
        "| with a random 3-D rotation too |",
        "|---|---|---:|---:|---:|",
    ]
    for (mr, tr), (h, w) in (((5, 2), (256, 512)), ((6, 2), (512, 1024))):
        to_sphere = ToSphere(mr, tr, stages=(0, 1, 2, 3), max_depth=16)
        with tempfile.TemporaryDirectory() as cache:
            rates = []
            for kwargs in ({}, {"cache_dir": cache}, {"cache_dir": cache, "rotation": True}):
                rotation = kwargs.pop("rotation", False)
                ds = SyntheticPanoramas(
                    "train",
                    sizes=(count, 0, 0),
                    height=h,
                    width=w,
                    to_sphere=to_sphere,
                    transform=training_transforms(rotation_degrees=180 if rotation else 0),
                    **kwargs,
                )
                ds[0]  # sampling maps, first render into the cache
                for i in range(count):
                    ds.read(i)
                rates.append(count / once(lambda ds=ds: [ds[i] for i in range(count)]))
        lines.append(f"| {mr},{tr} | {h}x{w} | {rates[0]:.1f} | {rates[1]:.1f} | {rates[2]:.1f} |")
    lines.append("")
    return lines


PREDICT_WORKER = """
import json, sys, time
from sphgnn.inference import DepthPredictor
predictor = DepthPredictor(sys.argv[1], device="cpu")
start = time.perf_counter()
predictor.predict_file(sys.argv[2], sys.argv[3], overwrite=True)
seconds = time.perf_counter() - start
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the parent through fork and exec
status = open("/proc/self/status").read().split("VmHWM:")[1].split()[0]
print(json.dumps({"seconds": seconds, "peak_mib": int(status) / 1024}))
"""


def section_predict(repeat: int) -> list[str]:
    """``predict.py``'s time and peak memory (a fresh process per size) against the input size."""
    import json
    import subprocess
    import tempfile
    from pathlib import Path

    import cv2

    from sphgnn.data import render_panorama
    from sphgnn.runtime import build_model, save_checkpoint

    lines = [
        "## Prediction against the input size",
        "",
        "`DepthPredictor.predict_file` (what `predict.py` runs per input: read and check the file, "
        "predict at the training size, interpolate a map of at most 1024 rows, resize to the "
        "input, write the depth PNG at the input's size, a preview and a point cloud of at most "
        "2048 / 1024 rows) on a JPEG of each size, with the synthetic default's model "
        "(untrained weights), in a fresh process each: wall time of the call (the first call of "
        "the process, sampling maps included) and the process's peak resident memory (Python, "
        "torch and the model included).",
        "",
        "| input | JPEG (MB) | time (s) | peak memory (MiB) |",
        "|---|---:|---:|---:|",
    ]
    config = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ckpt = save_checkpoint(
            tmp / "model.pt",
            {"model": build_model(config).state_dict(), "config": config.to_dict()},
        )
        rgb, _ = render_panorama(0, 470, 512, 1024)
        for h in (512, 1024, 2048, 5000):
            image = tmp / f"pano_{h}.jpg"
            cv2.imwrite(str(image), cv2.resize(rgb, (2 * h, h))[..., ::-1])
            out = subprocess.run(
                [sys.executable, "-c", PREDICT_WORKER, str(ckpt), str(image), str(tmp / "out")],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            r = json.loads(out.splitlines()[-1])
            size = image.stat().st_size / 1e6
            lines.append(f"| {2 * h}x{h} | {size:.1f} | {r['seconds']:.2f} | {r['peak_mib']:.0f} |")
    lines.append("")
    return lines


SECTIONS: dict[str, Callable[[int], list[str]]] = {
    "geometry": section_geometry,
    "layers": section_layers,
    "model": section_model,
    "training": section_training,
    "memory": section_memory,
    "peers": section_peers,
    "inference": section_inference,
    "data": section_data,
    "predict": section_predict,
}
"""The CPU sections, in the order of docs/benchmarks.md; ``device`` (an accelerator, with
``--device``) runs only when asked for."""


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """Run the chosen sections and print the markdown (also written to ``--output`` if given)."""
    parser = command_parser(__doc__)
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=[*SECTIONS, "device"],
        help=f"default: {' '.join(SECTIONS)} on the CPU; device with --device",
    )
    parser.add_argument("--repeat", type=int, default=10, help="calls per cached timing (median)")
    parser.add_argument(
        "--device",
        default="cpu",
        help="the accelerator of the device section (e.g. cuda); the others measure the CPU",
    )
    parser.add_argument(
        "--output", help="write the markdown here (atomically) as well as to stdout"
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    if args.sections is None:
        args.sections = ["device"] if args.device != "cpu" else list(SECTIONS)
    keep_freed_memory()  # as the CLIs: the figures are what users get

    command = "python scripts/benchmark.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# Benchmarks",
        "",
        f"Produced by `{command.strip()}` on {dt.date.today().isoformat()}.",
        "",
        f"Machine: {machine_description()}.",
        "",
    ]
    for name in args.sections:
        if name == "device":
            lines += section_device(args.repeat, args.device)
        else:
            lines += SECTIONS[name](args.repeat)
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.output:
        atomic_write_bytes(args.output, text.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
