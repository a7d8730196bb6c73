"""Hierarchy build times and the panorama <-> sphere maps."""

from __future__ import annotations

import numpy as np

from sphgnn import graph, mesh, sampling
from studies.profiling import (
    median_time,
)

from .common import clear_geometry_caches, ms, once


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
