"""Ordered-neighbour mesh convolutions as PyG ``MessagePassing`` layers, one layer a module:
:mod:`.base` (:class:`OrderedNeighbourConv`: the stencil and its execution paths),
:mod:`.mesh_conv` (:class:`MeshConv`, :class:`OrientedMeshConv`), :mod:`.subdivnet_conv`.

Every node ``i`` has up to three neighbours in *slots* 0..2: the source ``j`` of the edge
``j -> i`` whose ``edge_type`` is ``k`` fills slot ``k`` (at most one edge per slot and node; an
empty slot reads zeros). The layers first build the stencil ``[x_i, x_n1(i), x_n2(i), x_n3(i)]``
and then combine it; they differ only in the combination.

Two ways to build the stencil give the same numbers:

* generic: ``forward(x, edge_index, edge_type)`` on any graph with slots, as a message passing
  (messages ``x_j`` scattered into slot ``edge_type`` of their target); edge order is irrelevant.
* fast: ``forward(x, nbr=nbr)`` for graphs where every node has all three slots, as on the
  icosphere (``nbr`` [N, 3] from :func:`sphgnn.graph.sphere_graph`): one gather, no scatter.
  ``x`` may then carry leading batch dimensions, ``[..., N, C]``, all sharing one ``nbr``. The
  topology can be precomputed once as a :class:`Stencil` (:func:`build_stencil`), or as a
  :class:`sphgnn.nn.GroupedLayout` that keeps a whole network's features grouped by orientation
  class (its :class:`LayoutStencil`: no reordering between layers).

Orientation-aware layers (``num_orientations = 2``, :class:`OrientedMeshConv`) keep one weight set
per triangle orientation class and read each node's class from ``orientation`` (or the stencil).
"""

from .base import INITS, OrderedNeighbourConv
from .mesh_conv import MeshConv, OrientedMeshConv
from .subdivnet_conv import SubdivNetConv

__all__ = ["INITS", "MeshConv", "OrderedNeighbourConv", "OrientedMeshConv", "SubdivNetConv"]
