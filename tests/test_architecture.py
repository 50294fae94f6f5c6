"""The package's import graph stays a one-way street (docs/architecture.md): no module cycle,
no package importing one above its layer, and `msotq` imports at the top of each module."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parent.parent / "src" / "msotq"

# Low to high. A module imports only its own package or a lower rank; two packages of the
# same rank stay independent of each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("", "_core", "errors", "types"),
    ("geometry", "config", "calibration"),
    ("io",),
    ("sim",),
    ("slam", "perception", "locomotion"),
    ("planning", "control"),
    ("eval",),
    ("mission",),
    ("app",),
    ("cli",),
    ("__main__",),
)
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}

# Modules that import msotq inside a function, and why: each wraps a heavy optional package,
# or is the CLI, whose commands import what they run so that `msotq --help` stays quick.
LAZY_IMPORTS_ALLOWED = ("msotq.cli",)
MAX_LINES = 600  # a file a newcomer reads in one sitting


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = list(p.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The msotq module an import names (a package's `__init__` for `from pkg import x`)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, path: Path) -> list[tuple[str, bool]]:
    """(imported msotq module, at the module's top level) for every import statement."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    top = {id(node) for node in tree.body}
    for node in tree.body:  # `if TYPE_CHECKING:` blocks count as the top level
        if isinstance(node, ast.If):
            top |= {id(n) for n in node.body}
    out = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [mod] + [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in MODULES]
        for n in names:
            if n == "msotq" or n.startswith("msotq."):
                target = _resolve(n)
                if target is not None and target != module:
                    out.append((target, id(node) in top))
    return out


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_package_has_a_layer() -> None:
    assert {_package(m) for m in MODULES} <= set(RANK), {_package(m) for m in MODULES} - set(RANK)


def test_no_module_imports_a_package_above_its_layer_or_beside_it() -> None:
    bad = []
    for module, imports in GRAPH.items():
        src = _package(module)
        for target, _ in imports:
            dst = _package(target)
            if dst != src and RANK[dst] >= RANK[src]:
                bad.append(f"{module} -> {target}")
    assert not bad, "\n".join(sorted(set(bad)))


def test_no_import_cycle() -> None:
    edges = {m: {t for t, _ in imports} for m, imports in GRAPH.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycles.append(" -> ".join(path[path.index(t):] + [t]))
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [m])
    assert not cycles, "\n".join(cycles)


def test_msotq_imports_sit_at_the_top_of_each_module() -> None:
    lazy = sorted({f"{m} -> {t}" for m, imports in GRAPH.items() for t, at_top in imports
                   if not at_top and not m.startswith(LAZY_IMPORTS_ALLOWED)})
    assert not lazy, "\n".join(lazy)


def test_no_source_file_is_over_the_limit() -> None:
    long = {str(p.relative_to(SRC)): n for p in SRC.rglob("*.py") if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, long


def test_the_checker_sees_a_cycle_and_an_upward_import(tmp_path: Path) -> None:
    """The walk itself: a planted upward import and a relative import resolve as they should."""
    pkg = tmp_path / "msotq"
    (pkg / "types").mkdir(parents=True)
    (pkg / "types" / "__init__.py").write_text("from msotq.mission import run\n")
    (pkg / "mission").mkdir()
    (pkg / "mission" / "__init__.py").write_text("from . import loop\n")
    (pkg / "mission" / "loop.py").write_text("def f():\n    from msotq.types import x\n")
    global MODULES
    saved = MODULES
    try:
        MODULES = {"msotq.types": pkg / "types" / "__init__.py", "msotq.mission": pkg / "mission" / "__init__.py",
                   "msotq.mission.loop": pkg / "mission" / "loop.py"}
        assert _imports("msotq.types", MODULES["msotq.types"]) == [("msotq.mission", True)]
        assert _imports("msotq.mission", MODULES["msotq.mission"]) == [("msotq.mission.loop", True)]
        assert _imports("msotq.mission.loop", MODULES["msotq.mission.loop"]) == [("msotq.types", False)]
    finally:
        MODULES = saved
