"""The package's layout rules, read from the import statements of every module (module-level
and function-local alike, by ``ast``): data flows one way, from the simulator's floors up
to the jobs and the commands.

* ``tune``, ``sweep`` and ``report`` never import each other;
* nothing outside ``jaxquad/cli`` imports ``jaxquad.cli`` (the commands sit on top);
* the lower floors (simulator, batch engine, configuration, jobs, statistics, tables,
  plotting helpers) import none
  of ``tune``, ``sweep``, ``report``, ``cli``;
* no circle of imports between modules (package ``__init__`` facades aside).
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "jaxquad"
UPPER = {"tune", "sweep", "report"}
LOWER = {
    "plant", "fuzzy", "control", "sim", "numerics", "batch", "config", "jobs", "stats", "tables",
    "plotting",
}  # fmt: skip


def _module(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """The jaxquad modules ``path`` imports (``from a.b import c``: ``a.b.c`` if that is a
    module, else ``a.b``)."""
    out = set()
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):  # imports for type checkers only are no dependency
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            node.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("jaxquad")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("jaxquad"):
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    out.add(sub if sub in MODULES else node.module)
    return out


FILES = sorted(ROOT.rglob("*.py"))
MODULES = {_module(p) for p in FILES}
GRAPH = {_module(p): _imports(p) for p in FILES}


def _floor(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_the_graph_is_read():
    assert "jaxquad.jobs.chunks" in GRAPH["jaxquad.sweep.run"]
    assert len(GRAPH) > 60


@pytest.mark.parametrize("floor", sorted(UPPER))
def test_tune_sweep_report_never_import_each_other(floor):
    bad = {
        (m, i)
        for m, deps in GRAPH.items()
        if _floor(m) == floor
        for i in deps
        if _floor(i) in UPPER - {floor}
    }
    assert not bad, sorted(bad)


def test_nothing_below_the_commands_imports_cli():
    bad = {
        (m, i)
        for m, deps in GRAPH.items()
        if _floor(m) != "cli"
        for i in deps
        if _floor(i) == "cli"
    }
    assert not bad, sorted(bad)


def test_lower_floors_import_no_upper_floor():
    bad = {
        (m, i)
        for m, deps in GRAPH.items()
        if _floor(m) in LOWER
        for i in deps
        if _floor(i) in UPPER | {"cli"}
    }
    assert not bad, sorted(bad)


def test_no_import_circles():
    """Depth-first search for a cycle, the facades (``jaxquad``, ``jaxquad.<pkg>``
    ``__init__``) left out: they re-export for users."""
    facades = {_module(p) for p in FILES if p.name == "__init__.py"}
    graph = {m: {d for d in deps if d not in facades and d != m} for m, deps in GRAPH.items()}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in graph.get(m, ()):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in facades and m not in state:
            visit(m)
    assert not cycles, cycles


def test_jobs_import_the_modules_they_use_not_the_facade():
    """``import jaxquad`` (the facade) is for users; tune, sweep, report and jobs import the
    modules they use (so an import reads as a dependency)."""
    bad = {(m, i) for m, deps in GRAPH.items() if _floor(m) in UPPER | {"jobs"} for i in deps}
    bad = {(m, i) for m, i in bad if i == "jaxquad"}
    assert not bad, sorted(bad)


def test_no_module_imports_jax_private_modules():
    """The package uses JAX's public API only (``jax._src`` moves between releases)."""
    bad = []
    for p in FILES:
        for node in ast.walk(ast.parse(p.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            bad += [(_module(p), n) for n in names if n.startswith("jax._src")]
    assert not bad, sorted(set(bad))
