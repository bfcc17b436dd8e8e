"""The host-side batch engine: every (seed, gain set) pair, chunked, over devices, as a tidy
table (:mod:`~jaxquad.batch.engine`), gain sets (:mod:`~jaxquad.batch.gains`), results
(:mod:`~jaxquad.batch.results`), CSV tables (:mod:`~jaxquad.batch.table`)."""

from jaxquad.batch.chunks import iter_chunks, n_chunks
from jaxquad.batch.engine import (
    CACHE_SIZE,
    DEFAULT_CHUNK,
    DEFAULT_LANES,
    cache_info,
    compile_per_device,
    run,
    signature,
    trajectories,
)
from jaxquad.batch.gains import grid_gains, stack_gains
from jaxquad.batch.results import BatchResult
from jaxquad.batch.table import Table, read_csv
from jaxquad.sim.lanes import from_lanes, to_lanes

__all__ = [
    "CACHE_SIZE",
    "DEFAULT_CHUNK",
    "DEFAULT_LANES",
    "BatchResult",
    "Table",
    "cache_info",
    "compile_per_device",
    "from_lanes",
    "grid_gains",
    "iter_chunks",
    "n_chunks",
    "read_csv",
    "run",
    "signature",
    "stack_gains",
    "to_lanes",
    "trajectories",
]
