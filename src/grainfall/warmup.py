"""The first run on a machine: numba compiles the cpu kernels a run needs, on every core.

numba compiles a kernel at its first call and keeps it in its cache (beside the module, or in
the user's cache folder where the package's folder is read-only), so only a machine's first
run pays, and then for about half a minute on 2 cores: more than the run itself. Compiling
holds one core, so :class:`Warmup` compiles what the run will need later (the passes' kernels,
then the renderer's) in a second process while the run's own process compiles the block
steps' kernels and the frame encoder; both fill the same cache, and the run loads from it.
``GRAINFALL_WARMUP=0`` leaves the second process out (to measure what it saves:
``benchmarks/first_run.py``).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Iterable

import numpy as np

#: About how long this machine's first run compiles (2 cores), for the line that says so.
FIRST_RUN_SECONDS = 30


def _cached(dispatcher) -> bool:
    """Whether numba's cache holds a kernel compiled from this source of ``dispatcher``
    (False where that cannot be told)."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # numba's cache layout is its own: where it changed, say cold
        return False


def _kernels(rules, present: set[int]) -> list:
    """The numba kernels of a sparse cpu run with ``rules`` whose grid holds (or gains) the
    materials ``present``: the block steps', the frame encoder's and the passes' it runs."""
    from .backends import cpu, levelling, sliding
    from .io import zstd

    kernels = [cpu._run_sparse, zstd._encode_parts]
    if any(fluid.material in present for fluid in rules.levelling):
        kernels.append(levelling.level_fluid)
    if any(grain.material in present for grain in rules.sliding):
        kernels.append(sliding._scan_moves)
    return kernels


def cold(rules, present: set[int]) -> bool:
    """Whether a cpu run of ``rules`` holding the materials ``present`` would compile kernels
    first (numba's cache holds none for one of them)."""
    return not all(_cached(kernel) for kernel in _kernels(rules, present))


class Warmup:
    """Compiles, in a process of its own, the kernels of the passes of a grid holding the
    materials ``present`` (ids into ``table``) and, with ``pictures``, the renderer's.

    :meth:`wait_for_passes` returns once the passes' kernels are in the cache (or the process
    failed: the run then compiles them itself). The process ends with the run's, and ignores
    Ctrl-C, which is the run's to handle.
    """

    def __init__(self, table: dict, present: Iterable[int], pictures: bool) -> None:
        context = multiprocessing.get_context("spawn")  # a fresh interpreter: no threads
        self._passes_ready = context.Event()
        self._process = context.Process(
            target=_compile, args=(table, sorted(present), pictures, self._passes_ready),
            name="grainfall-warmup", daemon=True,
        )  # fmt: skip
        self._process.start()

    def wait_for_passes(self, timeout: float = 300.0) -> None:
        while self._process.is_alive() and not self._passes_ready.wait(0.1):
            timeout -= 0.1
            if timeout <= 0:
                return

    def close(self) -> None:
        """Let the process finish what it compiles (the run's pictures load it), or end it
        where the run ends first."""
        if self._process.is_alive():
            self._process.join(timeout=120)
        if self._process.is_alive():
            self._process.terminate()


def _compile(table: dict, present: list[int], pictures: bool, passes_ready) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.stdout = sys.stderr = open(os.devnull, "w")  # quiet for the process's life
    from . import render, rules
    from .backends.cpu import CpuBackend
    from .materials import MaterialTable

    materials = MaterialTable.from_dict(table)
    try:
        compiled = rules.compile(materials)
        if compiled.levelling or compiled.sliding:
            rng = np.random.default_rng(0)
            cells = rng.choice(np.array(present, dtype=np.uint8), size=(8, 8, 8))
            CpuBackend(cells, compiled).passes(3, 0)
    finally:
        passes_ready.set()
    if pictures:
        render.image(np.ones((4, 4, 4), np.uint8), materials, render.Camera(), (8, 8))
