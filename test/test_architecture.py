"""The tree is the architecture: layers import only downwards, no import cycle (function-local imports counted,
``TYPE_CHECKING`` ones excepted), rclpy only in the nodes and the ROS client, and no class over 300 lines or
function over 120 (as the AST spans them, docstrings included)."""

from __future__ import annotations

import ast
import importlib
import warnings
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "altitude_lqg"

# bottom to top: a module imports its own layer and the ones before it, never one after
LAYERS = (
    "core",
    "plant",
    "synthesis",
    "estimation",
    "flight",
    "estimators",
    "config",
    "analysis",
    "sim",
    "identification",
    "px4",
    "evaluation",
    "demo",
    "testing",
    "cli",
    "nodes",
)
ROS_CLIENT = "altitude_lqg.demo.client"
ROS_MODULES = ("rclpy", "rosidl_runtime_py", "rclpy_message_converter")
MAX_CLASS_LINES = 300
MAX_FUNCTION_LINES = 120


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out.update(id(n) for n in ast.walk(node))
    return out


def imports(name: str) -> set[str]:
    """Every module ``name`` imports (package modules resolved, others by their top name), at any depth."""
    path = MODULES[name]
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    skip = _type_checking_nodes(tree)
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            if t in MODULES:
                out.add(t)
            elif not t.startswith("altitude_lqg"):
                out.add(t.split(".")[0])
    out.discard(name)
    return out


def unresolved_imports(path: Path) -> list[str]:
    """The package modules ``path`` imports that are not in the tree (a 0.1.0 path: it would only warn)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names if a.name.startswith("altitude_lqg") and a.name not in MODULES]
        elif isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").startswith("altitude_lqg"):
            if node.module not in MODULES:
                out.append(node.module or "")
    return out


def layer(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else None


def test_every_module_is_in_a_layer() -> None:
    top = [n for n in MODULES if n != "altitude_lqg" and n.count(".") == 1 and n.split(".")[1] not in LAYERS]
    assert top == ["altitude_lqg._compat"], f"modules outside every layer: {top}"
    assert {n.split(".")[1] for n in MODULES if n.count(".") >= 1} - {"_compat"} == set(LAYERS)


def test_every_import_names_a_module_of_the_tree() -> None:
    root = PACKAGE.parent
    files = [p for n, p in MODULES.items() if n != "altitude_lqg._compat"]
    files += [p for folder in ("test", "scripts", "benchmarks", "launch") for p in (root / folder).rglob("*.py")]
    old = {str(p.relative_to(root)): u for p in files if (u := unresolved_imports(p))}
    assert not old, old


def test_layers_import_only_downwards() -> None:
    wrong = []
    for name in MODULES:
        own = layer(name)
        if own is None:
            continue
        for target in imports(name):
            other = layer(target)
            if other is not None and LAYERS.index(other) > LAYERS.index(own):
                wrong.append(f"{name} ({own}) imports {target} ({other})")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycle() -> None:
    graph = {n: {t for t in imports(n) if t in MODULES} for n in MODULES}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_rclpy_only_in_the_nodes_and_the_ros_client() -> None:
    found = sorted(n for n in MODULES if imports(n) & set(ROS_MODULES))
    outside = [n for n in found if not n.startswith("altitude_lqg.nodes.") and n != ROS_CLIENT]
    assert not outside, f"rclpy imported outside nodes/ and the ROS client: {outside}"
    assert ROS_CLIENT in found and "altitude_lqg.nodes.controller_ros" in found  # the rule is not vacuous


def test_no_class_over_300_lines_and_no_function_over_120() -> None:
    big = []
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            limit = (
                MAX_CLASS_LINES
                if isinstance(node, ast.ClassDef)
                else MAX_FUNCTION_LINES
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                else None
            )
            if limit is not None:
                span = node.end_lineno - node.lineno + 1
                if span > limit:
                    big.append(f"{name}.{node.name}: {span} lines (at most {limit})")
    assert not big, "\n".join(big)


@pytest.mark.parametrize("old", ["design", "model", "params", "fused_estimator", "estimator", "simulation"])
def test_old_module_paths_warn_and_resolve_to_the_new_modules(old: str) -> None:
    from altitude_lqg._compat import MOVED

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(f"altitude_lqg.{old}")
    assert module is importlib.import_module(f"altitude_lqg.{MOVED[old]}")
    assert any(issubclass(w.category, DeprecationWarning) and MOVED[old] in str(w.message) for w in caught)


def test_old_names_in_moved_packages_warn() -> None:
    import altitude_lqg.flight as flight
    from altitude_lqg.flight.controller import FlightController

    with pytest.warns(DeprecationWarning, match="altitude_lqg.flight.controller"):
        assert flight.FlightController is FlightController


def test_the_architecture_page_draws_these_layers_in_this_order() -> None:
    text = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    picture = text.split("<!-- layers -->", 1)[1].split("```")[1]
    drawn = [line.split("/")[0] for line in picture.splitlines() if line[:1].isalpha()]
    assert drawn == list(reversed(LAYERS))


def test_the_changelog_lists_every_moved_module() -> None:
    from altitude_lqg._compat import FORWARDED, MOVED

    text = (PACKAGE.parent / "CHANGELOG.rst").read_text()
    rows = {old: f"``altitude_lqg.{old}`` -> ``altitude_lqg.{new}``" for old, new in {**MOVED, **FORWARDED}.items()}
    missing = [old for old, row in rows.items() if row not in text]
    assert not missing, missing
