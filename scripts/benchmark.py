"""Speed and memory of sphgnn, written as markdown (docs/benchmarks.md is produced by this script).

python scripts/benchmark.py                                # all sections, to stdout
python scripts/benchmark.py --output docs/benchmarks.md    # what the docs show
python scripts/benchmark.py --sections geometry --repeat 20
"""

from __future__ import annotations

import argparse
import datetime as dt
import statistics
import sys
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode
from torch_geometric.data import Batch

from sphgnn import graph, mesh, sampling
from sphgnn._io import atomic_write_bytes
from sphgnn.models import SphereDepthUNet
from sphgnn.nn import MeshConv, MeshPool, OrientedMeshConv, build_stencil, stencil_index
from sphgnn.training import load_config
from studies.profiling import machine_description, median_time, profile_in_subprocess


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


def matmul_gflops(n: int = 2048, repeat: int = 5) -> float:
    """The machine's fp32 matrix-multiply throughput (torch.mm of two n x n matrices)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    return 2 * n**3 / median_time(lambda: torch.mm(a, b), repeat) / 1e9


def count_flops(fn: Callable[[], object]) -> int:
    """Floating-point operations of one call of ``fn``, as ``FlopCounterMode`` counts them."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def section_layers(repeat: int) -> list[str]:
    """Markdown lines of the layers section: convolutions, pooling and the whole SphereDepthUNet."""
    torch.manual_seed(0)
    batch, channels = 4, 64
    peak = matmul_gflops()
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

    params = sum(p.numel() for p in SphereDepthUNet(5, 2).parameters())
    lines += [
        "",
        "### SphereDepthUNet",
        "",
        f"Parameters at width 1.0 (the paper's channels), TR 2: **{params:,}**. "
        "Forward: eval mode, no",
        "grad. Training step: forward, multi-scale log loss, backward, Adam step. Each row runs",
        "in a fresh process; memory is the process's peak resident set minus its size once the "
        "model,",
        "optimizer and input exist (activations, gradients, optimizer state). GFLOP/s from",
        "`torch.utils.flop_counter` (matrix products only) over the measured time.",
        "",
        "| MR,TR | width | batch | checkpoint | forward (ms) | train step (ms) "
        "| peak extra memory (MiB) | forward GFLOP/s | train GFLOP/s |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    configs = [(mr, 2, w, b, False) for mr in (5, 6) for w in (0.25, 1.0) for b in (1, 4)]
    configs.append((6, 2, 1.0, 4, True))
    for mr, tr, width, b, ckpt in configs:
        h = 2 ** (mr + tr + 1)  # Table 1: the panorama size of SR = MR + TR
        config = load_config(
            None,
            [
                f"model.mr={mr}",
                f"model.tr={tr}",
                f"model.width={width}",
                "model.num_pools=5",
                f"model.activation_checkpointing={ckpt}",
                f"data.height={h}",
                f"data.width={2 * h}",
            ],
        )
        r = profile_in_subprocess(config, batch=b, repeat=max(2, repeat // 3))
        lines.append(
            f"| {mr},{tr} | {width} | {b} | {'yes' if ckpt else 'no'} "
            f"| {ms(r['forward'])} | {ms(r['train'])} "
            f"| {r['memory_mib']:.0f} | {r['forward_flops'] / r['forward'] / 1e9:.1f} "
            f"| {r['train_flops'] / r['train'] / 1e9:.1f} |"
        )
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
    from sphgnn.training import build_model, save_checkpoint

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
    "data": section_data,
    "predict": section_predict,
}


def main(argv: list[str] | None = None) -> None:
    """Run the chosen sections and print the markdown (also written to ``--output`` if given)."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sections", nargs="+", choices=sorted(SECTIONS), default=list(SECTIONS))
    parser.add_argument("--repeat", type=int, default=10, help="calls per cached timing (median)")
    parser.add_argument(
        "--output", help="write the markdown here (atomically) as well as to stdout"
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")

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
        lines += SECTIONS[name](args.repeat)
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.output:
        atomic_write_bytes(args.output, text.encode())


if __name__ == "__main__":
    main()
