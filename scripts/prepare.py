"""Make a dataset ready for training (Matterport3D's skyboxes and depth views -> panoramas).

The program is :mod:`sphgnn.cli.prepare` (also installed as ``sphgnn-prepare``); ``--help`` lists
its options.
"""

import sys

from sphgnn.cli.prepare import main

if __name__ == "__main__":
    sys.exit(main())
