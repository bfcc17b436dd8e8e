"""Numerics for the suite: x64 is enabled so reference tests can ask for float64 explicitly;
code under test is always called with explicit dtypes. Tolerances per dtype live in TOL.

Every test process, in-process and subprocess alike, uses one persistent JAX compilation
cache (``JAXQUAD_TEST_JAX_CACHE``, default ``$TMPDIR/jaxquad-test-cache``): it is set in
the environment here, before JAX is imported, so the subprocesses (CLI runs, notebook
kernels, documentation blocks) inherit it. A program that two tests build (a second
``jit`` of the same closure, the same rollout in another file or process) compiles once per
run of the suite (measured: the stress-screen test of ``test_tune.py`` 113 s -> 60 s on a
fresh cache). Programs under 0.5 s of compilation are not stored.

Compilation is most of the suite's time, so the x64 suite compiles with most XLA
optimisations off (``JAX_DISABLE_MOST_OPTIMIZATIONS``: LLVM at -O0 without its expensive
passes; the HLO passes, fusion included, still run): measured on the 2-core machine with a
cold cache, 21 min 17 s -> 13 min 8 s. The numbers are IEEE arithmetic either way, but not
the same bits: a vectorised and a scalar loop, or two programs, may round differently at
-O0 where the optimised code agrees. So a test that compares programs or shapes bit for bit
(or to a few ulps) is marked ``optimized`` and runs compiled as users run it: the switch
happens before the test's fixtures are set up, clears JAX's compiled-function caches and the
batch engine's, and is inherited by the test's subprocesses. The float32 suite
(``tests/f32``, the user's default path) and ``JAXQUAD_TEST_OPTIMIZED=1`` run everything
optimised.

``JAXQUAD_TEST_X64=0`` leaves x64 off (the default user path) and collects only the float32
suite in ``tests/f32``; otherwise ``tests/f32`` is skipped at collection. ``make test`` runs
both: ``pytest`` and ``JAXQUAD_TEST_X64=0 pytest tests/f32``.
"""

import os
import sys
import tempfile
from pathlib import Path

CACHE = os.environ.get(
    "JAXQUAD_TEST_JAX_CACHE", str(Path(tempfile.gettempdir()) / "jaxquad-test-cache")
)
os.environ["JAX_COMPILATION_CACHE_DIR"] = CACHE  # before JAX reads its configuration
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
X64 = os.environ.get("JAXQUAD_TEST_X64", "1") != "0"
OPTIMIZED = os.environ.get("JAXQUAD_TEST_OPTIMIZED", "0") == "1" or not X64
os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "0" if OPTIMIZED else "1"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

F32_DIR = Path(__file__).parent / "f32"

if X64:
    jax.config.update("jax_enable_x64", True)


_unoptimized = [not OPTIMIZED]  # the compiler setting in force in this process


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Switch to optimised compilation for an ``optimized`` test (and back after it)."""
    off = not OPTIMIZED and item.get_closest_marker("optimized") is None
    if off == _unoptimized[0]:
        return
    _unoptimized[0] = off
    jax.config.update("jax_disable_most_optimizations", off)
    os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1" if off else "0"  # for subprocesses
    jax.clear_caches()  # no program compiled the other way is reused
    engine = sys.modules.get("jaxquad.batch.engine")
    if engine is not None:
        engine._CACHE.clear()


def pytest_ignore_collect(collection_path, config):
    in_f32 = collection_path == F32_DIR or F32_DIR in collection_path.parents
    if X64 and in_f32:
        return True
    if not X64 and not in_f32 and collection_path.suffix == ".py":
        return True
    return None


#: relative / absolute tolerances by dtype, for comparisons against float64 references
TOL = {
    jnp.float32: dict(rtol=1e-5, atol=1e-6),
    jnp.float64: dict(rtol=1e-10, atol=1e-12),
}


@pytest.fixture(params=[jnp.float32, jnp.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param
