"""Command-line entry points: ``sphgnn-train``, ``sphgnn-evaluate``, ``sphgnn-predict``.

The same programs run as ``python scripts/train.py`` and so on. Each ``main(argv)`` returns its
exit code: 0 done, 1 some inputs failed (predict), 2 bad arguments, config or files, 130
interrupted.
"""

import logging


def setup_logging() -> None:
    """Show the library's INFO lines (run folder, validation results) on stdout, as plain text."""
    logging.basicConfig(
        level=logging.INFO,
        format="%(message)s",
        force=True,
        handlers=[logging.StreamHandler(__import__("sys").stdout)],
    )
