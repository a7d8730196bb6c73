"""sphgnn: graph neural networks on the icosphere (SphereDepth, Yan et al., 3DV 2022)."""
__version__ = "0.1.0"
