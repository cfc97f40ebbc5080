"""The package's imports point down the data flow, and none goes round in a circle.

The layers are written down here, once, lowest first; docs/architecture.md
explains them. A module may import its own layer and the layers below it,
never one above. Imports inside functions count: deferring an import to
dodge a circle or an upward arrow hides it, it does not remove it.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE = "thermal_odometry_cli"
ROOT = Path(__file__).resolve().parent.parent / PACKAGE

# (layer, the modules in it by dotted prefix under the package), in the order of
# the data flow, lowest first
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    (
        "hardware facts",
        ("errors", "progress", "mlx90640", "lens", "servo_spec", "robust", "__init__"),
    ),
    ("dataset", ("dataset",)),
    ("rig", ("rig",)),
    ("sim", ("sim",)),  # emulates the rig's devices on the rig's own codecs
    ("model", ("model",)),
    ("training", ("training",)),
    ("evaluation", ("evaluation", "viz")),
    ("pipelines", ("sweep", "demo", "live")),
    ("release", ("release",)),
    ("cli", ("cli", "__main__")),
]


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path) -> set[str]:
    """The package's modules ``name`` imports, anywhere in its file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                module = ".".join([PACKAGE, *base, *(node.module or "").split(".")]).strip(".")
            else:
                module = node.module or ""
            targets = [module] + [f"{module}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            if t == PACKAGE or t.startswith(PACKAGE + "."):
                found.add(t.removeprefix(PACKAGE).removeprefix("."))
    return found


def _resolve(target: str, modules: dict[str, Path]) -> str | None:
    """The module an import names (``a.b.C`` is module ``a.b`` when there is no ``a.b.C``)."""
    while target and target not in modules:
        target = target.rpartition(".")[0]
    return target if target in modules else ("__init__" if target == "" else None)


def layer_of(module: str) -> int:
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if module == p or module.startswith(p + "."):
                return i
    raise AssertionError(f"{PACKAGE}.{module} is in no layer: add it to LAYERS")


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    modules["__init__"] = ROOT / "__init__.py"
    modules.pop("", None)
    graph = {}
    for name, path in modules.items():
        deps = {_resolve(t, modules) for t in _imports(name if name != "__init__" else "", path)}
        graph[name] = {d for d in deps if d is not None and d != name}
    return graph


def test_every_module_has_a_layer() -> None:
    for module in _graph():
        layer_of(module)


def test_no_import_points_up_the_layers() -> None:
    upward = [
        f"{PACKAGE}.{m} ({LAYERS[layer_of(m)][0]}) imports {PACKAGE}.{d} ({LAYERS[layer_of(d)][0]})"
        for m, deps in sorted(_graph().items())
        for d in sorted(deps)
        if layer_of(d) > layer_of(m)
    ]
    assert not upward, "\n".join(upward)


def test_no_import_circle() -> None:
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []
    circles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                circles.append(" -> ".join([*stack[stack.index(d) :], d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not circles, "\n".join(circles)


def test_the_checker_sees_the_imports_and_the_layers(tmp_path: Path) -> None:
    """The checks above can fail: they see imports anywhere, and order the layers."""
    assert layer_of("dataset.writer") < layer_of("training.fit") < layer_of("cli.learn")
    assert layer_of("rig.labels") < layer_of("sim.servo")
    src = "def f():\n    from thermal_odometry_cli.training.fit import train\n"
    src += "import thermal_odometry_cli.sim\nfrom . import writer\n"
    path = tmp_path / "probe.py"
    path.write_text(src)
    found = _imports("dataset.probe", path)
    assert found == {"training.fit", "training.fit.train", "sim", "dataset", "dataset.writer"}
    with pytest.raises(AssertionError, match="in no layer"):
        layer_of("somewhere_new")


def test_the_architecture_page_lists_the_layers_in_order() -> None:
    page = (ROOT.parent / "docs" / "architecture.md").read_text()
    positions = [page.find(f"**{name}**") for name, _ in LAYERS]
    missing = [n for (n, _), p in zip(LAYERS, positions, strict=True) if p < 0]
    assert not missing, f"docs/architecture.md does not name the layers {missing}"
    assert positions == sorted(positions)


BENCHMARKS = sorted(p.stem for p in (Path(__file__).parent / "benchmarks").glob("*.py"))


@pytest.mark.parametrize("name", [b for b in BENCHMARKS if b != "__init__"])
def test_every_benchmark_imports(name: str) -> None:
    # benchmarks run on demand, so a name the package no longer exports would break
    # a documented command unnoticed; importing each one catches it
    importlib.import_module(f"tests.benchmarks.{name}")
