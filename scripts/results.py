"""Train and evaluate the study of configs/results.yaml on synthetic scenes and write
docs/results.md.

    python scripts/results.py      # the full study (about an hour on 2 CPU cores)
    python scripts/results.py --seeds 0 --budget train.epochs=2 --out /tmp/study \
        --report /tmp/results.md

Finished runs are kept in --out and not trained again, and a run killed midway continues from
its last.pt: an interrupted study resumes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sphgnn.cli import setup_logging
from studies.profiling import machine_description
from studies.results import run_study

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    """Run the study; returns the exit code."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/results", help="where the runs live")
    parser.add_argument("--report", default=str(ROOT / "docs" / "results.md"))
    parser.add_argument("--seeds", nargs="+", type=int, help="override the study's seeds")
    parser.add_argument(
        "--budget", nargs="+", metavar="KEY=VALUE", help="override the study's budget"
    )
    args = parser.parse_args(argv)
    setup_logging()  # each run's folder and validation lines
    command = "python scripts/results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    run_study(
        ROOT / "configs",
        Path(args.out),
        Path(args.report),
        command.strip(),
        machine_description(),
        args.seeds,
        args.budget,
    )
    print(f"written {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
