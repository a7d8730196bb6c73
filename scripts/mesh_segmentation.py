"""Per-vertex part labels on procedural meshes, segmented by a mesh UNet of sphgnn layers.

    python scripts/mesh_segmentation.py          # under a minute on 2 CPU cores
    python scripts/mesh_segmentation.py --epochs 20 --json

Each shape is a trimesh primitive of :mod:`mesh_classification` (cylinder, cone or capsule, random
proportions), coarsened to subdivision connectivity by :func:`sphgnn.remesh.star_remesh` (the
icosphere's vertices cast onto its surface), then stretched and rotated at random. Every vertex is
labelled by its part in the shape's own frame, ``end`` (a cylinder's caps, a cone's base, a
capsule's hemispheres) or ``side``, and :func:`sphgnn.graph.vertex_to_face` moves the labels to the
faces by vote. The network sees rotation-invariant face features only and predicts each face's
part: OrientedMeshConv + BatchNorm + ReLU with MeshPool down two levels, MeshUnpool back up with
skips, a linear head per face; :func:`sphgnn.graph.face_to_vertex` would carry its scores back to
the vertices.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch
import trimesh
from mesh_classification import example_main, face_features, fit, primitive
from torch_geometric.loader import DataLoader

from sphgnn.cli import error_boundary
from sphgnn.graph import SphereHierarchy, vertex_to_face
from sphgnn.nn import MeshPool, MeshUnpool, NodeBatchNorm, OrientedMeshConv
from sphgnn.remesh import star_remesh

SHAPES = ("cylinder", "cone", "capsule")
PARTS = ("side", "end")


def part_labels(kind: str, vertices: np.ndarray) -> np.ndarray:
    """The part of each vertex [V] of a remeshed primitive in its own frame (axis ``z``)."""
    z = vertices[:, 2]
    if kind == "cylinder":  # the flat caps
        return (np.abs(z) >= z.max() - 1e-6).astype(np.int64)
    if kind == "cone":  # the flat base
        return (z <= z.min() + 1e-6).astype(np.int64)
    radius = np.hypot(vertices[:, 0], vertices[:, 1]).max()  # capsule: the hemispheres
    return (np.abs(z) > z.max() - radius + 1e-6).astype(np.int64)


def make_dataset(size: int, seed: int, level: int, offset: int = 0) -> list[SphereHierarchy]:
    """Samples ``offset .. offset + size`` of the shape set ``seed`` (deterministic)."""
    samples = []
    for i in range(offset, offset + size):
        rng = np.random.default_rng([seed, i])
        kind = SHAPES[i % len(SHAPES)]
        shape = primitive(kind, rng)
        data = star_remesh(
            torch.from_numpy(shape.vertices), torch.from_numpy(shape.faces.T.copy()), level
        )
        labels = torch.from_numpy(part_labels(kind, data.pos.double().numpy()))
        stretch = np.diag(rng.uniform(0.8, 1.25, size=3))
        rotation = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        vertices = data.pos.double().numpy() @ (rotation @ stretch).T
        data.pos = torch.from_numpy(vertices.astype(np.float32))
        faces = data[f"face_{level}"].t().numpy()
        data.x = torch.from_numpy(face_features(vertices, faces, data[f"nbr_{level}"].numpy()))
        data.y = vertex_to_face(labels, data[f"face_{level}"])
        samples.append(data)
    return samples


def _block(c_in: int, c_out: int, init: str) -> torch.nn.ModuleDict:
    return torch.nn.ModuleDict(
        {"conv": OrientedMeshConv(c_in, c_out, init=init), "bn": NodeBatchNorm(c_out)}
    )


class MeshSegmenter(torch.nn.Module):
    """A three-level mesh UNet: a class score per face of the finest level, on any
    :class:`~sphgnn.graph.MeshHierarchy` (closed, or open: empty slots read zeros)."""

    def __init__(
        self,
        in_channels: int,
        num_classes: int,
        max_level: int,
        width: int = 32,
        init: str = "torch",
    ):
        super().__init__()
        self.max_level = max_level
        down = [(in_channels, width), (width, 2 * width), (2 * width, 2 * width)]
        self.down = torch.nn.ModuleList(_block(c_in, c_out, init) for c_in, c_out in down)
        up = [(4 * width, width), (2 * width, width)]
        self.up = torch.nn.ModuleList(_block(c_in, c_out, init) for c_in, c_out in up)
        self.pool, self.unpool = MeshPool("max"), MeshUnpool("copy")
        self.head = torch.nn.Linear(width, num_classes)

    @staticmethod
    def _apply(block: torch.nn.ModuleDict, x: torch.Tensor, graph) -> torch.Tensor:
        # the fast path where the level has full slot tables, the generic one on an open mesh
        out = block["conv"](
            x,
            graph.edge_index,
            graph.edge_type,
            nbr=getattr(graph, "nbr", None),
            orientation=graph.orientation,
        )
        return torch.relu(block["bn"](out))

    def forward(self, data) -> torch.Tensor:
        """Logits ``[faces of the finest level, num_classes]`` of a batch of hierarchies."""
        top = self.max_level
        graphs = {level: data.graph(level) for level in (top, top - 1, top - 2)}
        skips, x = [], data.x
        for k, block in enumerate(self.down):
            x = self._apply(block, x, graphs[top - k])
            if k < 2:
                skips.append(x)
                x = self.pool(x)
        for k, block in enumerate(self.up):
            x = torch.cat([self.unpool(x), skips.pop()], dim=1)
            x = self._apply(block, x, graphs[top - 1 + k])
        return self.head(x)


def run(
    epochs: int = 8,
    train: int = 120,
    test: int = 60,
    level: int = 3,
    seed: int = 0,
    init: str = "torch",
) -> dict:
    """Train on ``train`` shapes, report the per-face accuracy on ``test`` others; ``init``: the
    convolutions' weight initialisation (:data:`sphgnn.nn.conv.INITS`)."""
    torch.manual_seed(seed)
    start = time.perf_counter()
    train_set = make_dataset(train, seed, level)
    test_set = make_dataset(test, seed, level, offset=train)
    model = MeshSegmenter(train_set[0].x.size(1), len(PARTS), level, init=init)
    fit(model, train_set, epochs, batch_size=8)
    correct = total = ends = 0
    with torch.no_grad():
        for batch in DataLoader(test_set, batch_size=16):
            correct += int((model(batch).argmax(dim=1) == batch.y).sum())
            total += batch.y.numel()
            ends += int(batch.y.sum())
    return {
        "accuracy": correct / total,
        "majority": max(ends, total - ends) / total,
        "seconds": time.perf_counter() - start,
    }


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, train and test once, and print the result (the UNet pools twice:
    level 2 at least)."""
    return example_main(
        argv,
        __doc__,
        run,
        2,
        lambda r: f"per-face accuracy {r['accuracy']:.3f} (majority class {r['majority']:.2f})",
    )


if __name__ == "__main__":
    sys.exit(main())
