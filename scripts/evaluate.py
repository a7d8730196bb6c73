"""Evaluate a checkpoint: the paper's Table 5 columns (MRE, MAE, RMSE, RMSE(log), delta 1-3).

The program is :mod:`sphgnn.cli.evaluate` (also installed as ``sphgnn-evaluate``); ``--help`` lists
its options.
"""

import sys

from sphgnn.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
