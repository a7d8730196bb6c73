"""Train SphereDepth (or the equirectangular baseline): ``sphgnn-train``, ``scripts/train.py``.

The program is :mod:`sphgnn.cli.train` (also installed as ``sphgnn-train``); ``--help`` lists its
options.
"""

import sys

from sphgnn.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
