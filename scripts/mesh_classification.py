"""Shape classification with sphgnn layers inside an ordinary PyG model and DataLoader.

    python scripts/mesh_classification.py                      # about a minute on 2 CPU cores
    python scripts/mesh_classification.py --epochs 20 --train 400 --json

The data set is procedural and deterministic per (seed, index): a trimesh primitive (box, cylinder,
capsule or cone) with random extents, a random anisotropic stretch and a random rotation, remeshed
to subdivision connectivity by casting the vertices of an icosphere level radially onto its surface
(every primitive is convex around its centre). All samples then share the icosphere's hierarchy, so
each one is a :class:`sphgnn.graph.SphereHierarchy` carrying rotation-invariant face features
``x`` and a label ``y``; PyG's DataLoader batches them (``level_batch(0)`` gives the
level-0 batch vector for the readout). The network: OrientedMeshConv + BatchNorm + ReLU and
MeshPool per level, a global mean pool and a linear classifier.
"""

from __future__ import annotations

import inspect
import json
import sys
import time

import numpy as np
import torch
import trimesh
from torch_geometric.loader import DataLoader
from torch_geometric.nn import global_mean_pool

from sphgnn import mesh
from sphgnn.cli import command_parser, error_boundary
from sphgnn.graph import SphereHierarchy
from sphgnn.nn import MeshPool, NodeBatchNorm, OrientedMeshConv
from sphgnn.nn.conv import INITS

CLASSES = ("box", "cylinder", "capsule", "cone")


def primitive(kind: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """A convex trimesh primitive with random proportions, centred at its centre of mass."""
    a, b = rng.uniform(0.6, 1.4, size=2)
    if kind == "box":
        shape = trimesh.creation.box(extents=(2 * a, 2 * b, rng.uniform(1.2, 2.8)))
    elif kind == "cylinder":
        shape = trimesh.creation.cylinder(radius=a, height=2 * b, sections=48)
    elif kind == "capsule":
        shape = trimesh.creation.capsule(radius=0.6 * a, height=2 * b, count=[24, 24])
    else:
        shape = trimesh.creation.cone(radius=a, height=2.5 * b, sections=48)
    shape.apply_translation(-shape.center_mass)
    return shape


def radial_remesh(shape: trimesh.Trimesh, directions: np.ndarray) -> np.ndarray:
    """Where the rays from the origin along ``directions`` [V, 3] leave a convex mesh: [V, 3]."""
    normals = shape.face_normals
    offsets = np.einsum(
        "fi,fi->f", normals, shape.triangles[:, 0]
    )  # plane n . p = offset, > 0 inside
    facing = directions @ normals.T  # [V, F]
    dist = np.where(facing > 1e-9, offsets / np.where(facing > 1e-9, facing, 1.0), np.inf).min(
        axis=1
    )
    return directions * dist[:, None]


def face_features(vertices: np.ndarray, faces: np.ndarray, nbr: np.ndarray) -> np.ndarray:
    """Rotation- and scale-invariant features per face [F, 4]: normalised centroid distance, area,
    alignment of the normal with the radial direction, and mean cosine to the three neighbours'
    normals."""
    tri = vertices[faces]
    centroid = tri.mean(axis=1)
    centroid = centroid - centroid.mean(axis=0)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / (2 * area[:, None])
    radius = np.linalg.norm(centroid, axis=1)
    radial = np.einsum("fi,fi->f", normal, centroid / radius[:, None])
    bend = np.einsum("fi,fki->f", normal, normal[nbr]) / 3
    return np.stack([radius / radius.mean(), area / area.mean(), radial, bend], axis=1).astype(
        np.float32
    )


def make_dataset(size: int, seed: int, level: int, offset: int = 0) -> list[SphereHierarchy]:
    """Samples ``offset .. offset + size`` of the shape set ``seed`` (deterministic)."""
    directions = mesh.icosphere(level)[0]
    faces = mesh.icosphere(level, "north")[1]
    nbr = mesh.neighbours(level, "north")[0]
    samples = []
    for i in range(offset, offset + size):
        rng = np.random.default_rng([seed, i])
        label = i % len(CLASSES)
        shape = primitive(CLASSES[label], rng)
        stretch = np.diag(rng.uniform(0.8, 1.25, size=3))
        rotation = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        vertices = radial_remesh(shape, directions) @ (rotation @ stretch).T
        data = SphereHierarchy(level, "north")
        data.x = torch.from_numpy(face_features(vertices, faces, nbr))
        data.y = torch.tensor([label])
        samples.append(data)
    return samples


class MeshClassifier(torch.nn.Module):
    """OrientedMeshConv + BatchNorm + ReLU then MeshPool at each level ``max_level .. 1``, a mean
    readout at level 0 and a linear layer. Takes a batch of :class:`SphereHierarchy` samples."""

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
        channels = [in_channels] + [width * 2 ** min(k, 2) for k in range(max_level + 1)]
        self.convs = torch.nn.ModuleList(
            OrientedMeshConv(c_in, c_out, check_slots=False, init=init)
            for c_in, c_out in zip(channels[:-1], channels[1:])
        )
        self.norms = torch.nn.ModuleList(NodeBatchNorm(c) for c in channels[1:])
        self.pool = MeshPool("max")
        self.head = torch.nn.Linear(channels[-1], num_classes)

    def forward(self, data) -> torch.Tensor:
        """Class logits ``[num_graphs, num_classes]`` of a batch of hierarchies."""
        x = data.x
        for k, level in enumerate(range(self.max_level, -1, -1)):
            g = data.graph(level)
            x = torch.relu(
                self.norms[k](
                    self.convs[k](x, g.edge_index, g.edge_type, orientation=g.orientation)
                )
            )
            if level:
                x = self.pool(x)  # children of face i are 4i .. 4i+3, in a batch too
        return self.head(global_mean_pool(x, data.level_batch(0)))


def fit(model: torch.nn.Module, train_set: list, epochs: int, batch_size: int) -> None:
    """Adam (learning rate 3e-3, cosine schedule) on the cross-entropy of ``model(batch)`` against
    ``batch.y``: ``epochs`` passes over ``train_set`` in shuffled batches; leaves it in eval
    mode."""
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, epochs)
    loader = DataLoader(train_set, batch_size=batch_size, shuffle=True)
    for _ in range(epochs):
        model.train()
        for batch in loader:
            optimizer.zero_grad()
            torch.nn.functional.cross_entropy(model(batch), batch.y).backward()
            optimizer.step()
        scheduler.step()
    model.eval()


def run(
    epochs: int = 12,
    train: int = 240,
    test: int = 80,
    level: int = 3,
    seed: int = 0,
    init: str = "torch",
) -> dict:
    """Train on ``train`` shapes, report accuracy on ``test`` others (chance: 1 / 4); ``init``:
    the convolutions' weight initialisation (:data:`sphgnn.nn.conv.INITS`)."""
    torch.manual_seed(seed)
    start = time.perf_counter()
    train_set = make_dataset(train, seed, level)
    test_set = make_dataset(test, seed, level, offset=train)
    model = MeshClassifier(train_set[0].x.size(1), len(CLASSES), level, init=init)
    fit(model, train_set, epochs, batch_size=16)
    correct = 0
    with torch.no_grad():
        for batch in DataLoader(test_set, batch_size=32):
            correct += int((model(batch).argmax(dim=1) == batch.y).sum())
    return {
        "accuracy": correct / test,
        "chance": 1 / len(CLASSES),
        "seconds": time.perf_counter() - start,
    }


def example_main(argv, doc: str, run, min_level: int, describe) -> int:
    """The command line of the shape examples: ``run(epochs, train, test, level, seed, init)`` once
    (defaults: ``run``'s own), then ``describe(result)`` and the budget, or one JSON line of the
    result and the budget."""
    defaults = {k: v.default for k, v in inspect.signature(run).parameters.items()}
    parser = command_parser(doc)
    parser.add_argument("--epochs", type=int, default=defaults["epochs"])
    parser.add_argument("--train", type=int, default=defaults["train"], help="training shapes")
    parser.add_argument("--test", type=int, default=defaults["test"], help="test shapes")
    parser.add_argument(
        "--level", type=int, default=defaults["level"], help="icosphere level of the shapes"
    )
    parser.add_argument("--seed", type=int, default=defaults["seed"])
    parser.add_argument(
        "--init", choices=INITS, default=defaults["init"], help="the convolutions' weight init"
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON line")
    args = parser.parse_args(argv)
    for name in ("epochs", "train", "test"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1")
    if args.level < min_level:
        parser.error(f"--level must be at least {min_level}")
    result = run(args.epochs, args.train, args.test, args.level, args.seed, args.init)
    budget = {key: getattr(args, key) for key in ("train", "test", "epochs", "level", "init")}
    if args.json:
        print(json.dumps(result | budget))
    else:
        print(
            f"{describe(result)} on {args.test} shapes, {args.epochs} epochs on {args.train}, "
            f"{result['seconds']:.0f} s"
        )
    return 0


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, train and test once, and print the result."""
    return example_main(
        argv,
        __doc__,
        run,
        1,
        lambda r: f"test accuracy {r['accuracy']:.3f} (chance {r['chance']:.2f})",
    )


if __name__ == "__main__":
    sys.exit(main())
