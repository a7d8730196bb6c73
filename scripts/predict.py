"""Predict depth for equirectangular photos of any size.

The program is :mod:`sphgnn.cli.predict` (also installed as ``sphgnn-predict``); ``--help`` lists
its options.
"""

import sys

from sphgnn.cli.predict import main

if __name__ == "__main__":
    sys.exit(main())
