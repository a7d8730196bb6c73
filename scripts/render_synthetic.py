"""Render synthetic panoramas to files (colour PNG, 16-bit depth PNG in millimetres, a depth
preview).

python scripts/render_synthetic.py --out samples/ --seed 0 --index 900 --count 2 --height 256
"""

from __future__ import annotations

import sys
from pathlib import Path

from sphgnn.cli import command_parser, error_boundary
from sphgnn.data import render_panorama
from sphgnn.images import write_depth_png, write_rgb_png
from sphgnn.visualize import colorize_depth


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """Render the panoramas named on the command line; returns the exit code."""
    parser = command_parser(__doc__)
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
        write_rgb_png(f"{stem}_rgb.png", rgb)
        write_depth_png(f"{stem}_depth.png", depth)
        write_rgb_png(f"{stem}_depth_color.png", colorize_depth(depth))
        print(f"{stem}_rgb.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
