"""Evaluate a checkpoint: the paper's Table 5 columns (MRE, MAE, RMSE, RMSE(log), delta 1-3).

python scripts/evaluate.py --checkpoint runs/synthetic/best.pt
python scripts/evaluate.py --checkpoint best.pt --split test --baseline --panels 4 --point-clouds 2
python scripts/evaluate.py --checkpoint m3d.pt --set data.root=/data/m3d data.test_split=test.txt
python scripts/evaluate.py --checkpoint best.pt --tilt 10     # each panorama tilted by 10 degrees
python scripts/evaluate.py --checkpoint best.pt --pitch 5 --roll -3
python scripts/evaluate.py --checkpoint best.pt --protocol unifuse,spheredepth,median
"""

from __future__ import annotations

import sys

from ..protocols import PROTOCOLS, check_protocols
from ..runtime.evaluation import evaluate_checkpoint, format_table
from . import EXIT_FAILED, add_inference_options, command_parser, error_boundary, keep_freed_memory


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """``sphgnn-evaluate``: evaluate a checkpoint; returns the exit code (:mod:`sphgnn.cli`)."""
    keep_freed_memory()
    parser = command_parser(__doc__)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument(
        "--set",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="override the run's config (repeatable)",
    )
    parser.add_argument("--out", help="output folder (default: <run>/eval_<split>)")
    parser.add_argument(
        "--panels", type=int, default=0, help="write this many RGB | GT | prediction panels"
    )
    parser.add_argument(
        "--point-clouds", type=int, default=0, help="write this many coloured PLY point clouds"
    )
    parser.add_argument(
        "--median-scaling",
        action="store_true",
        help="scale each prediction by median(gt)/median(pred)",
    )
    parser.add_argument(
        "--baseline", action="store_true", help="also evaluate a constant (median training depth)"
    )
    parser.add_argument(
        "--tilt",
        type=float,
        default=0.0,
        metavar="DEG",
        help="tilt every panorama by DEG degrees about a random horizontal axis (seeded by the "
        "run's seed and the image's index)",
    )
    parser.add_argument(
        "--pitch", type=float, default=0.0, metavar="DEG", help="pitch the camera (degrees)"
    )
    parser.add_argument(
        "--roll", type=float, default=0.0, metavar="DEG", help="roll the camera (degrees)"
    )
    parser.add_argument(
        "--protocol",
        metavar="NAME[,NAME...]",
        help=f"score under these evaluation protocols too, one table each: {', '.join(PROTOCOLS)} "
        "(docs/protocols.md; without it: the run's own depth range, the spheredepth protocol "
        "for the shipped configs)",
    )
    add_inference_options(parser, "equirect map")
    args = parser.parse_args(argv)
    protocols = []
    if args.protocol is not None:
        try:
            protocols = check_protocols([n.strip() for n in args.protocol.split(",") if n.strip()])
        except ValueError as error:
            parser.error(f"--protocol: {error}")
    results = evaluate_checkpoint(
        args.checkpoint,
        args.split,
        args.set,
        out_dir=args.out,
        panels=args.panels,
        point_clouds=args.point_clouds,
        median_scaling=args.median_scaling,
        baseline=args.baseline,
        device=args.device,
        interpolation=args.interpolation,
        precision=args.precision,
        tilt=args.tilt,
        pitch=args.pitch,
        roll=args.roll,
        protocols=tuple(protocols),
    )
    print(format_table(results))
    print(f"\nwritten to {results['out_dir']} (metrics.json, metrics.csv)")
    method = next(iter(results["methods"].values()))
    if method["images"] == 0:
        print(
            f"error: no panorama of the {args.split} split had valid depth ({method['skipped']} "
            "skipped): nothing was evaluated",
            file=sys.stderr,
        )
        return EXIT_FAILED
    return 0


if __name__ == "__main__":
    sys.exit(main())
