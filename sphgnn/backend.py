"""Global switches of the layers' execution paths (as PyG's ``torch_geometric.backend``).

Every switch changes how a result is computed, never what it is: each fast path is tested against
the reference it replaces. Set them as module attributes, or for a block with :func:`switches`::

    with sphgnn.backend.switches(chunk_rows=0, gather_backward="scatter"):
        out = model(x)   # the reference paths
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

chunk_rows: int = 1024
"""Output rows per chunk of a LayoutStencil's no-grad CPU inference
(:class:`~sphgnn.nn.OrderedNeighbourConv`): at 64 to 512 channels a chunk's stencils are 1 to
8 MiB, about what the caches of a core hold; 0 gathers each layer's stencils whole first."""

gather_backward: str = "auto"
"""How the backward pass of a layout gather (:class:`~sphgnn.nn.GroupedLayout`: the stencil,
pooling, unpooling and packing gathers) sums the gradient of the rows read more than once:
``"gather"`` reads, for each source row, the positions that read it (every row of a closed mesh
is read equally often: one gather and contiguous adds, no scattered ones; on the CPU the same
sums in the same order, equal to the last bit); ``"scatter"``:
autograd's ``index_select`` backward (``index_add_``), the reference; ``"auto"``: the gather up
to :data:`gather_backward_max_channels` channels, where it is faster (docs/benchmarks.md), the
scatter above."""

gather_backward_max_channels: int = 64
"""The widest features whose gathers ``gather_backward = "auto"`` differentiates by a gather."""

GATHER_BACKWARDS = ("auto", "gather", "scatter")


@contextlib.contextmanager
def switches(**values: object) -> Iterator[None]:
    """Set switches of this module for the block, then restore them."""
    unknown = sorted(
        set(values) - {"chunk_rows", "gather_backward", "gather_backward_max_channels"}
    )
    if unknown:
        raise ValueError(f"unknown sphgnn.backend switch(es) {unknown}")
    if values.get("gather_backward", gather_backward) not in GATHER_BACKWARDS:
        raise ValueError(f"gather_backward must be one of {GATHER_BACKWARDS}")
    saved = {name: globals()[name] for name in values}
    globals().update(values)
    try:
        yield
    finally:
        globals().update(saved)


__all__ = [
    "GATHER_BACKWARDS",
    "chunk_rows",
    "gather_backward",
    "gather_backward_max_channels",
    "switches",
]
