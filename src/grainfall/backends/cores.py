"""How many threads the cpu backend should run, given what other processes use.

A step is a few parallel loops, and each ends when its slowest thread does. With every core
busy, the operating system keeps one of our threads waiting for a time slice at almost every
loop's end: beside one busy process on 2 cores, 2 threads ran the bowl at 128^3 at 35-41% of
their idle speed, 1 thread at 48-50% (``python benchmarks/busy.py``). So the backend asks
:class:`CoreShare` before it steps and runs one thread per core that others leave free.
"""

from __future__ import annotations

import os
import time

import numba

from ..errors import InputError

_TICKS_PER_SECOND = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _busy_and_total_ticks() -> tuple[int, int] | None:
    """Clock ticks all cores spent busy and in all, from ``/proc/stat`` (None if unreadable)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    # user nice system idle iowait irq softirq; steal (other machines' time) is not ours to use
    ticks = [int(v) for v in fields[1:8]]
    idle = ticks[3] + ticks[4]
    return sum(ticks) - idle, sum(ticks)


def fixed_threads() -> int | None:
    """The thread count ``GRAINFALL_THREADS`` fixes (None where it is unset), checked: an
    integer from 1 to numba's thread count, else an :class:`~grainfall.errors.InputError`
    (the command line checks it at start-up, before any work)."""
    fixed = os.environ.get("GRAINFALL_THREADS")
    if fixed is None:
        return None
    most = numba.config.NUMBA_NUM_THREADS
    if not (fixed.isascii() and fixed.isdigit()) or not 1 <= int(fixed) <= most:
        raise InputError(f"GRAINFALL_THREADS must be an integer in 1..{most}, got {fixed!r}")
    return int(fixed)


class CoreShare:
    """The cores that other processes leave to this one, re-measured every ``interval``
    seconds: all cores' busy time less this process's own CPU time, from ``/proc/stat``.

    :meth:`threads` is between 1 and numba's thread count (``NUMBA_NUM_THREADS``); where
    ``/proc/stat`` is missing (not Linux), it is always numba's thread count. The environment
    variable ``GRAINFALL_THREADS`` fixes it instead.
    """

    def __init__(self, interval: float = 0.25) -> None:
        self.interval = interval
        fixed = fixed_threads()
        self.most = numba.config.NUMBA_NUM_THREADS if fixed is None else fixed
        self._threads = self.most
        self._last = None if fixed is not None else self._sample()

    @staticmethod
    def _sample() -> tuple[float, float, int, int] | None:
        ticks = _busy_and_total_ticks()
        if ticks is None:
            return None
        return (time.monotonic(), time.process_time(), *ticks)

    def limit(self, most: int) -> None:
        """Run at most ``most`` threads (1 .. numba's thread count), to leave cores to other
        work of this process (the viewer compresses frames beside the stepping)."""
        self.most = max(1, min(int(most), numba.config.NUMBA_NUM_THREADS))
        self._threads = min(self._threads, self.most)

    def threads(self) -> int:
        """Threads to run now: one per core that others leave free, at least 1."""
        if self._last is None:
            return self.most
        now = time.monotonic()
        if now - self._last[0] < self.interval:
            return self._threads
        sample = self._sample()
        if sample is None:
            return self.most
        wall, cpu, busy, total = (a - b for a, b in zip(sample, self._last, strict=True))
        self._last = sample
        if total <= 0 or wall <= 0:
            return self._threads
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else self.most
        others = max(0.0, busy / _TICKS_PER_SECOND - cpu) / wall  # cores other processes used
        self._threads = max(1, min(self.most, round(cores - others)))
        return self._threads


_share: list[CoreShare] = []


def share() -> CoreShare:
    """The process's one :class:`CoreShare`, made on first use."""
    if not _share:
        _share.append(CoreShare())
    return _share[0]
