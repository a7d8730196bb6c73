"""Predict depth for equirectangular photos of any size.

    python scripts/predict.py pano.jpg more.png folder/ --checkpoint runs/demo/best.pt --out preds/

For each input: <name>_depth.png (uint16, millimetres: metres = value / 1000),
<name>_depth_color.png (a preview) and <name>.ply (coloured point cloud, up axis +z). A file that
is not a readable image, or not near 2:1, is reported and the others still run (exit code 1 if
any failed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..inference import DepthPredictor
from ..training import INTERPOLATIONS

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def expand(paths: list[str]) -> list[Path]:
    """The image files named or inside the named folders (sorted per folder)."""
    files = []
    for p in map(Path, paths):
        files += (
            sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if p.is_dir()
            else [p]
        )
    return files


def main(argv: list[str] | None = None) -> int:
    """``sphgnn-predict``: predict every input; returns the exit code (module docstring)."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("inputs", nargs="+", help="images or folders of images")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--out", default="predictions")
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--interpolation",
        choices=INTERPOLATIONS,
        help="sphere output -> depth map (default: the run's model.interpolation)",
    )
    args = parser.parse_args(argv)
    try:
        predictor = DepthPredictor(args.checkpoint, args.device, args.interpolation)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = 0
    for path in expand(args.inputs):
        try:
            out = predictor.predict_file(path, args.out)
            print(f"{path} -> {out['depth']}, {out['preview']}, {out['ply']}")
        except (FileNotFoundError, ValueError) as exc:
            failed += 1
            print(f"skipped {path}: {exc}", file=sys.stderr)
    return 1 if failed else 0
