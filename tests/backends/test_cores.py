"""The cpu backend's thread count: one thread per core that other processes leave free, and
the same cells whatever the count."""

import itertools

import numpy as np
import pytest

from grainfall import Simulation, scenes
from grainfall.backends import cores
from grainfall.errors import InputError


@pytest.fixture
def machine(monkeypatch):
    """A 2-core machine whose clocks and /proc/stat the test moves by hand."""
    clock = {"wall": 0.0, "cpu": 0.0, "busy": 0, "total": 0}
    monkeypatch.setattr(cores, "_busy_and_total_ticks", lambda: (clock["busy"], clock["total"]))
    monkeypatch.setattr(cores.time, "monotonic", lambda: clock["wall"])
    monkeypatch.setattr(cores.time, "process_time", lambda: clock["cpu"])
    monkeypatch.setattr(cores.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(cores.numba.config, "NUMBA_NUM_THREADS", 2)
    monkeypatch.setattr(cores, "_TICKS_PER_SECOND", 100)
    monkeypatch.delenv("GRAINFALL_THREADS", raising=False)

    def advance(seconds, ours, all_busy):
        """``seconds`` pass; this process uses ``ours`` cores, all processes ``all_busy``."""
        clock["wall"] += seconds
        clock["cpu"] += ours * seconds
        clock["busy"] += round(100 * all_busy * seconds)
        clock["total"] += round(100 * 2 * seconds)

    return advance


def test_one_thread_beside_a_busy_process_and_both_when_it_stops(machine):
    share = cores.CoreShare(interval=0.25)
    assert share.threads() == 2
    machine(1.0, ours=1.3, all_busy=2.0)  # another process took the rest of the machine
    assert share.threads() == 1
    machine(0.1, ours=1.0, all_busy=1.0)  # within the interval: no new measure
    assert share.threads() == 1
    machine(1.0, ours=1.0, all_busy=1.0)  # it has stopped
    assert share.threads() == 2


def test_the_environment_fixes_the_count(machine, monkeypatch):
    monkeypatch.setenv("GRAINFALL_THREADS", "1")
    share = cores.CoreShare()
    machine(1.0, ours=1.0, all_busy=1.0)
    assert share.threads() == 1
    monkeypatch.setenv("GRAINFALL_THREADS", "many")
    with pytest.raises(InputError, match=r"GRAINFALL_THREADS must be an integer in 1\.\.2"):
        cores.CoreShare()


def test_a_limit_caps_the_count(machine):
    share = cores.CoreShare()
    share.limit(1)  # as the viewer leaves a core to its frames
    machine(1.0, ours=1.0, all_busy=1.0)
    assert share.threads() == 1
    share.limit(5)
    assert share.threads() == 1  # until the next measure
    machine(1.0, ours=1.0, all_busy=1.0)
    assert share.threads() == 2  # numba's count at most


def test_without_proc_stat_every_thread_runs(machine, monkeypatch):
    monkeypatch.setattr(cores, "_busy_and_total_ticks", lambda: None)
    share = cores.CoreShare()
    machine(1.0, ours=1.0, all_busy=2.0)
    assert share.threads() == 2


class _Alternating:
    """Stands in for the process's CoreShare: 1, 2, 1, 2, ... threads, one count per call."""

    def __init__(self):
        self._counts = itertools.cycle([1, 2])

    def threads(self):
        return next(self._counts)


@pytest.mark.parametrize("sparse", [True, False])
def test_the_thread_count_never_changes_the_cells(monkeypatch, sparse):
    cells = scenes.builtin("layers", 24).cells()
    reference = Simulation(cells, scenes.builtin("layers", 24).materials, backend="reference")
    monkeypatch.setattr(cores, "_share", [_Alternating()])
    sim = Simulation(cells, reference.materials, backend="cpu", sparse=sparse)
    for _ in range(12):
        sim.step(5)
        reference.step(5)
    assert np.array_equal(sim.cells, reference.cells)
