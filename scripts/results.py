"""Train and evaluate the study of configs/results.yaml on synthetic scenes and write
docs/results.md.

    python scripts/results.py      # the full study (several hours on 2 CPU cores; resumable)
    python scripts/results.py --report-only   # the report from the stored runs, nothing trained
    python scripts/results.py --train-only --threads 1 &  python scripts/results.py --train-only \
        --threads 1     # two processes share the runs; then --report-only
    python scripts/results.py --seeds 0 --budget train.epochs=2 --out /tmp/study \
        --store /tmp/store --report /tmp/results.md

Finished runs are kept in the store (docs/results/runs/, committed) and never trained again; a
run killed midway continues from its last.pt in --out: an interrupted study resumes, also in a
later session. Study processes sharing --out and --store split the runs: each skips a run that
another holds (a claim in --out/.claims/). On 2 cores two single-thread processes train the
study's small models 1.3 to 1.4 times as fast as one process on both threads (docs/benchmarks.md);
--train-only then leaves the profiling and the report to one --report-only once both are done,
so that no timing is taken beside a training process.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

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
    parser.add_argument(
        "--train-only",
        action="store_true",
        help="train the missing runs, write no report (for processes sharing the runs)",
    )
    parser.add_argument(
        "--threads", type=int, help="torch threads of this process (default: torch's, the cores)"
    )
    parser.add_argument("--seeds", nargs="+", type=int, help="override the study's seeds")
    parser.add_argument(
        "--budget", nargs="+", metavar="KEY=VALUE", help="override the study's budget"
    )
    args = parser.parse_args(argv)
    if args.train_only and (args.report_only or args.reprofile):
        parser.error("--train-only writes no report: not with --report-only or --reprofile")
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads must be at least 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    setup_logging()  # each run's folder and validation lines
    command = "python scripts/results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    outcome = run_study(  # a stop signal keeps the run's last.pt: the same command goes on from it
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
        write=not args.train_only,
    )
    print(outcome if args.train_only else f"written {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
