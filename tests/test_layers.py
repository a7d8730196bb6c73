"""The package's layers: every module imports only its own layer or those below, with no cycle
and no import hidden inside a function; the library neither prints nor exits."""

import ast
import subprocess
import sys
from pathlib import Path

import sphgnn

PACKAGE = Path(sphgnn.__file__).parent

LAYERS = [
    {"sphgnn", "sphgnn._checks", "sphgnn._io", "sphgnn.backend"},
    {"sphgnn.mesh"},
    {"sphgnn.graph", "sphgnn.sampling", "sphgnn.remesh"},
    {"sphgnn.nn"},
    {"sphgnn.models", "sphgnn.testing"},
    {
        "sphgnn.data",
        "sphgnn.metrics",
        "sphgnn.protocols",
        "sphgnn.losses",
        "sphgnn.pointcloud",
        "sphgnn.visualize",
        "sphgnn.images",
    },
    {"sphgnn.runtime"},
    {"sphgnn.training", "sphgnn.inference"},
    {"sphgnn.cli"},
]
"""Bottom up: the package's helpers and switches, geometry, graphs and sampling, layers, models,
data / losses / metrics, the runtime that every use of a trained run shares, training and
inference beside each other, command lines. A subpackage is one unit."""


def unit(module: str) -> str:
    """The layer unit of a module: ``sphgnn.nn.conv`` -> ``sphgnn.nn``."""
    parts = module.split(".")
    return ".".join(parts[:2])


def layer(module: str) -> int:
    name = unit(module)
    return next(i for i, units in enumerate(LAYERS) if name in units)


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> list[tuple[str, bool]]:
    """(imported sphgnn module, at module level?) for every import statement of a file."""
    tree = ast.parse(path.read_text())
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    top = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets = [target] if node.module else [f"{target}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        found += [(t, id(node) in top) for t in targets if t == "sphgnn" or t.startswith("sphgnn.")]
    return found


def graph() -> dict[str, set[str]]:
    edges = {}
    for path in PACKAGE.rglob("*.py"):
        edges[module_name(path)] = {t for t, _ in imports(path)}
    return edges


def test_every_module_belongs_to_a_layer():
    for module in graph():
        assert layer(module) >= 0, module


def test_imports_point_down_never_up_or_across():
    for module, targets in graph().items():
        for target in targets:
            if unit(target) != unit(module):
                assert layer(target) <= layer(module), (
                    f"{module} imports {target} from a layer above"
                )
                # training and inference are siblings: neither stands on the other
                assert {unit(module), unit(target)} != {"sphgnn.training", "sphgnn.inference"}, (
                    f"{module} imports {target}"
                )


def test_inference_loads_neither_the_trainer_nor_its_tools():
    code = (
        "import sys, sphgnn.inference, sphgnn.cli.predict, sphgnn.cli.evaluate; "
        "print(sorted(m for m in sys.modules if m.startswith('sphgnn.training')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_no_import_inside_a_function():
    for path in PACKAGE.rglob("*.py"):
        hidden = [t for t, top in imports(path) if not top]
        assert not hidden, f"{module_name(path)} imports {hidden} inside a function"


def test_no_cycle_between_modules():
    edges = graph()
    modules = set(edges)
    resolve = lambda t: t if t in modules else t.rsplit(".", 1)[0]  # noqa: E731  from pkg import name
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in edges[m]:
            t = resolve(t)
            if t == m or t not in modules:
                continue
            assert state.get(t) != 1, "import cycle: " + " -> ".join([*stack, m, t])
            if t not in state:
                visit(t, [*stack, m])
        state[m] = 2

    for m in sorted(modules):
        if m not in state:
            visit(m, [])


def test_the_library_neither_prints_nor_exits():
    for path in PACKAGE.rglob("*.py"):
        if module_name(path).startswith("sphgnn.cli"):
            continue  # the command lines own messages and exit codes
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id not in ("print", "exit", "quit"), f"{path.name}:{node.lineno}"
            if isinstance(node, ast.Raise) and node.exc is not None:
                exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                assert getattr(exc, "id", None) != "SystemExit", f"{path.name}:{node.lineno}"
            if isinstance(node, ast.Attribute) and node.attr == "exit":
                assert getattr(node.value, "id", None) != "sys", f"{path.name}:{node.lineno}"
