"""Make a dataset ready for training (``sphgnn-prepare``, ``scripts/prepare.py``).

    python scripts/prepare.py matterport3d --root /data/matterport/v1/scans --out /data/m3d \
        --splits /data/matterport/tasks/benchmark

Matterport3D: each tripod spot's 6 skybox faces become an equirectangular colour JPEG and its 18
undistorted depth views (with undistorted_camera_parameters) an equirectangular range PNG
(uint16, 1/4000 m, 0 where no view sees), in the layout configs/matterport3d.yaml reads, with
split lists matterport3d_<split>.txt from --splits (a folder with scenes_<split>.txt) and
matterport3d_all.txt. One line per panorama: its valid share and depth range. Existing panoramas
are kept unless --overwrite. Exit codes: 0 done, 2 bad arguments or input tree.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .._io import check_writable
from ..data.prepare import prepare_matterport3d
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
    parser.add_argument("dataset", choices=("matterport3d",))
    parser.add_argument("--root", required=True, help="the dataset as downloaded (its houses)")
    parser.add_argument("--out", required=True, help="where the panoramas and lists go")
    parser.add_argument("--height", type=int, default=512, help="panorama rows (width: twice)")
    parser.add_argument("--splits", help="a folder with scenes_<split>.txt house lists")
    parser.add_argument("--overwrite", action="store_true", help="replace existing panoramas")
    args = parser.parse_args(argv)
    if args.height < 16 or args.height % 2:
        parser.error(f"--height must be an even number of rows >= 16, got {args.height}")
    setup_logging()
    out = check_writable(args.out, folder=True, name="--out")
    rows = prepare_matterport3d(
        args.root, out, args.height, _splits(args.splits), overwrite=args.overwrite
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
