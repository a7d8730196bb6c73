"""Make a dataset ready for training (``sphgnn-prepare``, ``scripts/prepare.py``).

    python scripts/prepare.py matterport3d --root /data/matterport/v1/scans --out /data/m3d \
        --splits /data/matterport/tasks/benchmark
    python scripts/prepare.py stanford2d3d --root /data/stanford2d3d --out /data/s2d3d_lists

Matterport3D: each tripod spot's 6 skybox faces become an equirectangular colour JPEG and its 18
undistorted depth views (with undistorted_camera_parameters) an equirectangular range PNG
(uint16, 1/4000 m, 0 where no view sees), in the layout configs/matterport3d.yaml reads, with
split lists matterport3d_<split>.txt from --splits (a folder with scenes_<split>.txt) and
matterport3d_all.txt. One line per panorama: its valid share and depth range. Existing panoramas
are kept unless --overwrite.

Stanford2D3D: nothing is copied (the loader converts its 1/512 m depth and makes the blank top and
bottom bands invalid as it reads); every panorama of the official fold 1 is read that way, one
line each (blank bands, valid share, depth range), and the fold's lists stanford2d3d_<split>.txt
(the validation panoramas the loader holds out included) are written to --out.

Exit codes: 0 done, 2 bad arguments or input tree.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .._io import check_writable
from ..data.prepare import prepare_matterport3d, prepare_stanford2d3d
from . import command_parser, error_boundary, setup_logging


def _splits(folder: str | None) -> dict[str, list[str]]:
    """``{split: houses}`` from the ``scenes_<split>.txt`` files of ``folder``."""
    if folder is None:
        return {}
    found = {
        path.stem.removeprefix("scenes_"): path.read_text().split()
        for path in sorted(Path(folder).glob("scenes_*.txt"))
    }
    if not found:
        raise ValueError(f"--splits {folder} holds no scenes_<split>.txt file")
    return found


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """``sphgnn-prepare``: prepare a dataset; returns the exit code (:mod:`sphgnn.cli`)."""
    parser = command_parser(__doc__)
    parser.add_argument("dataset", choices=("matterport3d", "stanford2d3d"))
    parser.add_argument("--root", required=True, help="the dataset as downloaded")
    parser.add_argument("--out", required=True, help="where the panoramas and lists go")
    parser.add_argument(
        "--height", type=int, help="matterport3d: panorama rows (width: twice; default 512)"
    )
    parser.add_argument(
        "--splits", help="matterport3d: a folder with scenes_<split>.txt house lists"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="matterport3d: replace existing panoramas"
    )
    args = parser.parse_args(argv)
    if args.dataset == "stanford2d3d" and (
        args.height is not None or args.splits is not None or args.overwrite
    ):
        parser.error(
            "--height, --splits and --overwrite are for matterport3d (stanford2d3d copies nothing)"
        )
    height = 512 if args.height is None else args.height
    if height < 16 or height % 2:
        parser.error(f"--height must be an even number of rows >= 16, got {height}")
    setup_logging()
    out = check_writable(args.out, folder=True, name="--out")
    if args.dataset == "stanford2d3d":
        rows = prepare_stanford2d3d(args.root, out)
        for r in rows:
            print(
                f"{r['split']} {r['area']}/{r['panorama']}: blank bands {r['top']} + "
                f"{r['bottom']} rows, {100 * r['valid']:.1f}% valid, "
                f"{r['min']:.2f}..{r['max']:.2f} m"
            )
        print(f"{len(rows)} panoramas of {args.root}; lists in {out} (stanford2d3d_*.txt)")
        return 0
    rows = prepare_matterport3d(
        args.root, out, height, _splits(args.splits), overwrite=args.overwrite
    )
    for r in rows:
        print(
            f"{r['house']}/{r['panorama']}: {100 * r['valid']:.1f}% valid, "
            f"{r['min']:.2f}..{r['max']:.2f} m"
        )
    print(f"{len(rows)} panoramas in {out} (lists: matterport3d_*.txt)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
