"""Train and evaluate the study of configs/results.yaml on synthetic scenes and write
docs/results.md.

    python scripts/results.py      # the full study (several hours on 2 CPU cores; resumable)
    python scripts/results.py --report-only   # the report from the stored runs, nothing trained
    python scripts/results.py --seeds 0 --budget train.epochs=2 --out /tmp/study \
        --store /tmp/store --report /tmp/results.md

Finished runs are kept in the store (docs/results/runs/, committed) and never trained again; a
run killed midway continues from its last.pt in --out: an interrupted study resumes, also in a
later session.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sphgnn.cli import command_parser, error_boundary, keep_freed_memory, setup_logging
from studies.profiling import machine_description
from studies.results import run_study

ROOT = Path(__file__).resolve().parent.parent


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """Run the study; returns the exit code."""
    keep_freed_memory()
    parser = command_parser(__doc__)
    parser.add_argument("--out", default="runs/results", help="where the runs live")
    parser.add_argument("--report", default=str(ROOT / "docs" / "results.md"))
    parser.add_argument(
        "--store",
        default=str(ROOT / "docs" / "results" / "runs"),
        help="where each finished run's results are kept",
    )
    parser.add_argument(
        "--report-only", action="store_true", help="train nothing: report the stored runs"
    )
    parser.add_argument(
        "--reprofile", action="store_true", help="time every row again (on a quiet machine)"
    )
    parser.add_argument("--seeds", nargs="+", type=int, help="override the study's seeds")
    parser.add_argument(
        "--budget", nargs="+", metavar="KEY=VALUE", help="override the study's budget"
    )
    args = parser.parse_args(argv)
    setup_logging()  # each run's folder and validation lines
    command = "python scripts/results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    run_study(  # a stop signal keeps the run's last.pt: the same command goes on from it
        ROOT / "configs",
        Path(args.out),
        Path(args.report),
        command.strip(),
        machine_description(),
        args.seeds,
        args.budget,
        Path(args.store),
        train=not args.report_only,
        reprofile=args.reprofile,
    )
    print(f"written {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
