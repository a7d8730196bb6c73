"""Render synthetic panoramas to files (colour PNG, 16-bit depth PNG in millimetres, a depth preview).

    python scripts/render_synthetic.py --out samples/ --seed 0 --index 900 --count 2 --height 256
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from sphgnn._io import atomic_write_bytes
from sphgnn.data import render_panorama
from sphgnn.inference import DEPTH_PNG_SCALE
from sphgnn.visualize import colorize_depth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--index", type=int, default=0, help="first panorama index")
    parser.add_argument("--count", type=int, default=1)
    parser.add_argument("--height", type=int, default=256, help="width is twice the height")
    args = parser.parse_args(argv)
    out = Path(args.out)
    for index in range(args.index, args.index + args.count):
        rgb, depth = render_panorama(args.seed, index, args.height, 2 * args.height)
        stem = out / f"synthetic_s{args.seed}_{index:06d}"
        mm = np.clip(np.round(depth * DEPTH_PNG_SCALE), 0, 65535).astype(np.uint16)
        for suffix, image in (("_rgb.png", rgb[..., ::-1]), ("_depth.png", mm),
                              ("_depth_color.png", colorize_depth(depth)[..., ::-1])):
            atomic_write_bytes(f"{stem}{suffix}", cv2.imencode(".png", image)[1].tobytes())
        print(f"{stem}_rgb.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
