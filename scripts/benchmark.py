"""Speed and memory of sphgnn, written as markdown (docs/benchmarks.md is produced by this script).

    python scripts/benchmark.py                                # all sections, to stdout
    python scripts/benchmark.py --output docs/benchmarks.md    # what the docs show
    python scripts/benchmark.py --sections geometry --repeat 20
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import cv2
import numpy as np
import torch

from sphgnn import __version__, graph, mesh, sampling
from sphgnn._io import atomic_write_bytes


def timed(fn: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``repeat`` calls, in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def once(fn: Callable[[], object]) -> float:
    return timed(fn, 1)


def ms(seconds: float) -> str:
    return f"{seconds * 1e3:.1f}"


def clear_geometry_caches() -> None:
    for cached in (mesh._native, mesh._get_level, graph._level_tensors):
        cached.cache_clear()
    for name in dir(sampling):
        fn = getattr(sampling, name)
        if hasattr(fn, "cache_clear"):
            fn.cache_clear()


def section_geometry(repeat: int) -> list[str]:
    lines = ["## Geometry", ""]
    lines += [
        "Icosphere hierarchy, cold (caches cleared): building every level up to `l` as numpy arrays",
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
        ("equirect -> sphere, RGB uint8, bilinear", lambda: sampling.equirect_to_sphere(rgb, level)),
        ("equirect -> sphere, depth float32, nearest",
         lambda: sampling.equirect_to_sphere(depth, level, mode="nearest")),
    ]
    values = sampling.equirect_to_sphere(rgb, level)
    rows += [
        ("sphere -> equirect, RGB, nearest", lambda: sampling.sphere_to_equirect(values, height, width)),
        ("sphere -> equirect, RGB, smooth",
         lambda: sampling.sphere_to_equirect(values, height, width, mode="smooth")),
    ]
    clear_geometry_caches()
    mesh.get_level(level)
    lines += [
        "",
        f"Panorama {height}x{width} <-> level {level} ({mesh.num_faces(level):,} faces). First call builds",
        f"and caches the maps for (level, H, W); cached is the median of {repeat} calls.",
        "",
        "| operation | first call (ms) | cached (ms) |",
        "|---|---:|---:|",
    ]
    for name, fn in rows:
        first = once(fn)
        lines.append(f"| {name} | {ms(first)} | {ms(timed(fn, repeat))} |")
    roundtrip = timed(lambda: sampling.sphere_to_equirect(sampling.equirect_to_sphere(rgb, level), height, width),
                      repeat)
    lines += ["", f"Round trip RGB (bilinear there, nearest back), cached: **{ms(roundtrip)} ms**.", ""]
    return lines


SECTIONS: dict[str, Callable[[int], list[str]]] = {"geometry": section_geometry}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    mem = ""
    try:
        mem = f", {os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB RAM"
    except (ValueError, OSError, AttributeError):
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}, torch {torch.__version__}, "
        f"numpy {np.__version__}, OpenCV {cv2.__version__}, sphgnn {__version__}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sections", nargs="+", choices=sorted(SECTIONS), default=list(SECTIONS))
    parser.add_argument("--repeat", type=int, default=10, help="calls per cached timing (median)")
    parser.add_argument("--output", help="write the markdown here (atomically) as well as to stdout")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")

    command = "python scripts/benchmark.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# Benchmarks",
        "",
        f"Produced by `{command.strip()}` on {dt.date.today().isoformat()}.",
        "",
        f"Machine: {machine()}.",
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
