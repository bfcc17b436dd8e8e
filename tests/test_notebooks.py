"""The notebooks (notebooks/NN_*.py, jupytext py:percent) run, and stay clean.

* Static checks on the sources (no kernel): they import only jaxquad's public modules,
  change no global JAX setting behind the user's back (``jax.config.update`` only as a
  visible top-level statement, and only for ``jax_enable_x64``; no ``JAX_*`` / ``XLA_*``
  environment variables), pick no matplotlib backend, and have the ``JAXQUAD_FAST`` knob.
  The checker itself is tested on sources that break each rule.
* Execution: every notebook runs top to bottom at ``JAXQUAD_FAST=1`` on the venv's
  ``python3`` kernel; any cell error fails the test. A last cell, added here, checks that
  the kernel imported jaxquad from this checkout, that x64 is still off and that the
  inline backend is in use. The kernels share the suite's persistent JAX compilation cache
  (``JAXQUAD_TEST_JAX_CACHE``, conftest.py), inherited through the environment and never
  set in a notebook.
"""

import ast
import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))

#: what a notebook may import from jaxquad (public packages and the documented report API)
PUBLIC = {
    "jaxquad",
    "jaxquad.batch",
    "jaxquad.fuzzy",
    "jaxquad.plant",
    "jaxquad.plotting",
    "jaxquad.report.figures",
    "jaxquad.report.paper",
    "jaxquad.sweep",
    "jaxquad.tune",
}


def _load_executor():
    spec = importlib.util.spec_from_file_location("nb_execute", ROOT / "notebooks" / "execute.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _dotted(node) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def problems(source: str) -> list[str]:
    """Rule violations of one notebook source (empty when clean)."""
    tree = ast.parse(source)
    out = []
    top = {id(s.value) for s in tree.body if isinstance(s, ast.Expr)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxquad") and a.name not in PUBLIC:
                    out.append(f"line {node.lineno}: import {a.name} (not public)")
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if mod.startswith("jaxquad"):
                if mod not in PUBLIC:
                    out.append(f"line {node.lineno}: from {mod} import ... (not public)")
                for a in node.names:
                    if a.name.startswith("_"):
                        out.append(f"line {node.lineno}: private name {a.name}")
        elif isinstance(node, ast.Call):
            name = _dotted(node.func)
            if name.endswith("config.update"):
                arg = node.args[0] if node.args else None
                flag = arg.value if isinstance(arg, ast.Constant) else None
                if flag != "jax_enable_x64" or id(node) not in top:
                    out.append(f"line {node.lineno}: {name}({flag!r}) hidden or not x64")
            if name.endswith(("matplotlib.use", "mpl.use", "switch_backend")):
                out.append(f"line {node.lineno}: {name}() picks a backend")
            if name.endswith(("environ.update", "environ.setdefault", "putenv")):
                out.append(f"line {node.lineno}: {name}() changes the environment")
        elif isinstance(node, ast.Subscript) and isinstance(node.ctx, ast.Store):
            if _dotted(node.value).endswith("environ"):
                out.append(f"line {node.lineno}: os.environ[...] = ... changes the environment")
        elif (
            isinstance(node, ast.Attribute)
            and node.attr.startswith("_")
            and not (node.attr.startswith("__") or node.attr in ("_replace", "_asdict", "_fields"))
        ):
            if _dotted(node).startswith(("jq.", "jaxquad.", "jt.", "js.")):
                out.append(f"line {node.lineno}: private attribute {_dotted(node)}")
    if "JAXQUAD_FAST" not in source:
        out.append("no JAXQUAD_FAST size knob")
    return out


def test_there_are_three_notebooks():
    assert [p.stem[:2] for p in NOTEBOOKS] == ["01", "02", "03"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_source_is_clean(path):
    assert problems(path.read_text()) == []


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_source_is_a_percent_notebook(path):
    import jupytext

    nb = jupytext.read(path)
    kinds = [c.cell_type for c in nb.cells]
    assert kinds[0] == "markdown" and nb.cells[0].source.startswith("# 0")
    assert kinds.count("markdown") >= 5 and kinds.count("code") >= 5
    assert nb.metadata["kernelspec"]["name"] == "python3"
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")


@pytest.mark.parametrize(
    "bad, why",
    [
        ("import jaxquad.sim.closed_loop\n", "not public"),
        ("from jaxquad.tune.loop import run_gradient\n", "not public"),
        ("from jaxquad import _private\n", "private name"),
        ("import jax\ndef f():\n    jax.config.update('jax_enable_x64', True)\n", "hidden"),
        ("import jax\njax.config.update('jax_platforms', 'cpu')\n", "not x64"),
        ("import matplotlib\nmatplotlib.use('Agg')\n", "backend"),
        ("import matplotlib.pyplot as plt\nplt.switch_backend('Agg')\n", "backend"),
        ("import os\nos.environ['XLA_FLAGS'] = '--x'\n", "environment"),
        ("import jaxquad as jq\njq.batch.engine._program\n", "private attribute"),
    ],
)
def test_checker_catches(bad, why):
    found = problems(bad + "JAXQUAD_FAST\n")
    assert any(why in p for p in found), found


def test_checker_accepts_a_visible_x64_switch():
    ok = "import jax\njax.config.update('jax_enable_x64', True)\n# JAXQUAD_FAST\n"
    assert problems(ok) == []
    assert problems("import jaxquad as jq\n") == ["no JAXQUAD_FAST size knob"]


CHECK = """
import json, sys, pathlib, jax, matplotlib, jaxquad
print("CHECK" + json.dumps({"jaxquad": str(pathlib.Path(jaxquad.__file__).resolve()),
    "prefix": sys.prefix, "x64": bool(jax.config.jax_enable_x64),
    "backend": matplotlib.get_backend()}))
"""


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_fast(path, tmp_path):
    import nbformat

    ex = _load_executor()
    out = tmp_path / f"{path.stem}.ipynb"  # kept by pytest's tmp_path for a look after a failure
    nb, _ = ex.execute(path, out, fast=True, timeout=900, append=CHECK)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    pictures = sum("image/png" in o.get("data", {}) for o in outputs)
    assert pictures >= 4, f"{pictures} figures"
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs)
    info = json.loads(text.split("CHECK", 1)[1])
    assert Path(info["jaxquad"]).is_relative_to(ROOT), info
    assert info["prefix"] == sys.prefix, info
    assert info["x64"] is False, info
    assert "inline" in info["backend"], info
    nbformat.validate(nb)
