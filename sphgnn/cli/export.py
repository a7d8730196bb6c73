"""Export a trained checkpoint to ONNX (``sphgnn-export``, ``scripts/export.py``).

    python scripts/export.py runs/demo/best.pt runs/demo/model.onnx

The file holds the whole model with its gather maps and the run's config; predict.py and
evaluate.py take it where they take a checkpoint (--checkpoint model.onnx), run by onnxruntime.
The export is checked against PyTorch on a random batch and the largest difference printed.
Needs `pip install sphgnn[onnx]`. Exit codes: 0 written, 2 bad arguments or checkpoint.
"""

from __future__ import annotations

import sys

from .._io import check_writable
from ..runtime import load_model
from ..runtime.onnx import export_onnx
from . import EXIT_USAGE, command_parser, error_boundary, keep_freed_memory


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """``sphgnn-export``: write the ONNX file; returns the exit code (:mod:`sphgnn.cli`)."""
    keep_freed_memory()
    parser = command_parser(__doc__)
    parser.add_argument("checkpoint", help="a best.pt / last.pt written by training")
    parser.add_argument("output", help="the .onnx file to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output")
    args = parser.parse_args(argv)
    out = check_writable(args.output)  # before the minutes of export work
    if out.exists() and not args.overwrite:
        print(f"error: {out} exists (--overwrite to replace it)", file=sys.stderr)
        return EXIT_USAGE
    model, config = load_model(args.checkpoint, "cpu")
    result = export_onnx(model, config, out)
    print(
        f"written {out} (outputs {', '.join(result['outputs'])}); largest difference from "
        f"PyTorch on a random batch: {result['max_abs_diff']:.2e}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
