"""Export a trained checkpoint to ONNX.

The program is :mod:`sphgnn.cli.export` (also installed as ``sphgnn-export``); ``--help`` lists
its options.
"""

import sys

from sphgnn.cli.export import main

if __name__ == "__main__":
    sys.exit(main())
