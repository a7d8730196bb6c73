"""Speed and memory of sphgnn, written as markdown (docs/benchmarks.md is produced by this script).

python scripts/benchmark.py                                # all sections, to stdout
python scripts/benchmark.py --output docs/benchmarks.md    # what the docs show
python scripts/benchmark.py --sections geometry --repeat 20
python scripts/benchmark.py --device cuda --output docs/benchmarks-gpu.md   # on a GPU
"""

from __future__ import annotations

import datetime as dt
import sys

from benchmarks import SECTIONS, section_device
from sphgnn._io import atomic_write_bytes
from sphgnn.cli import command_parser, error_boundary, keep_freed_memory
from studies.profiling import machine_description


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """Run the chosen sections and print the markdown (also written to ``--output`` if given)."""
    parser = command_parser(__doc__)
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=[*SECTIONS, "device"],
        help=f"default: {' '.join(SECTIONS)} on the CPU; device with --device",
    )
    parser.add_argument("--repeat", type=int, default=10, help="calls per cached timing (median)")
    parser.add_argument(
        "--device",
        default="cpu",
        help="the accelerator of the device section (e.g. cuda); the others measure the CPU",
    )
    parser.add_argument(
        "--output", help="write the markdown here (atomically) as well as to stdout"
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    if args.sections is None:
        args.sections = ["device"] if args.device != "cpu" else list(SECTIONS)
    keep_freed_memory()  # as the CLIs: the figures are what users get

    command = "python scripts/benchmark.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# Benchmarks",
        "",
        f"Produced by `{command.strip()}` on {dt.date.today().isoformat()}.",
        "",
        f"Machine: {machine_description()}.",
        "",
    ]
    for name in args.sections:
        if name == "device":
            lines += section_device(args.repeat, args.device)
        else:
            lines += SECTIONS[name](args.repeat)
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.output:
        atomic_write_bytes(args.output, text.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
