"""Layers for graphs on the icosphere: ordered-neighbour convolutions, hierarchy pooling, UNet
blocks."""

from .blocks import KERNELS, ConvBNReLU, MeshConvBlock, NodeBatchNorm
from .conv import MeshConv, OrderedNeighbourConv, OrientedMeshConv, SubdivNetConv
from .layout import GroupedLayout
from .pool import MeshPool, MeshUnpool
from .stencil import LayoutStencil, Stencil, build_stencil, stencil_index, validate_slots

__all__ = [
    "KERNELS",
    "ConvBNReLU",
    "GroupedLayout",
    "LayoutStencil",
    "MeshConv",
    "MeshConvBlock",
    "MeshPool",
    "MeshUnpool",
    "NodeBatchNorm",
    "OrderedNeighbourConv",
    "OrientedMeshConv",
    "Stencil",
    "SubdivNetConv",
    "build_stencil",
    "stencil_index",
    "validate_slots",
]
