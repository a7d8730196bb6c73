"""sphgnn: graph neural networks on the icosphere (SphereDepth, Yan et al., 3DV 2022)."""

import os

# OpenCV reads EXR (3D60 depth) only when this is set before cv2 is first used.
os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

__version__ = "0.1.0"
