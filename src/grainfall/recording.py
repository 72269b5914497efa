"""Recording and resuming runs: the loop that steps a scene or a simulation and saves its
frames as a run on disk (:mod:`grainfall.io.runs`), which ``grainfall run`` and ``grainfall
resume`` call.

>>> from grainfall import recording, scenes
>>> done = recording.record(scenes.builtin("pile", 32), "pile.zarr", steps=200)  # doctest: +SKIP
>>> done = recording.resume("pile.zarr", steps=400)                              # doctest: +SKIP
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .backends import resolve
from .distributed import UNIT, DistributedSimulation
from .errors import InputError
from .io.runs import (
    PartWriter,
    Run,
    RunError,
    RunLock,
    RunWriter,
    check_schedule,
    drop_after,
    on_root,
    open_run,
    resume_point,
    run_attrs,
    update_attrs,
)
from .scenes import Scene
from .simulation import Simulation
from .warmup import FIRST_RUN_SECONDS, Warmup, cold

#: About how long a run steps between two looks at whether it was asked to stop (Ctrl-C),
#: however far apart its frames are.
STRETCH_SECONDS = 0.25


@dataclass
class Recording:
    """What :func:`record` or :func:`resume` did.

    Attributes:
        path: the run folder.
        sim: the simulation, at its last step.
        first_step: the step the stepping started from.
        seconds: time spent stepping and saving (start-up excluded).
        interrupted: ``stop`` ended it before its last step.
    """

    path: Path
    sim: Any
    first_step: int
    seconds: float
    interrupted: bool


def record(
    source: Any,
    out: str | Path,
    steps: int,
    every: int = 25,
    *,
    backend: str = "auto",
    seed: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    stop: Callable[[], bool] | None = None,
    comm=None,
    pictures: bool = False,
) -> Recording:
    """Run ``source`` (a :class:`~grainfall.scenes.Scene`, or a
    :class:`~grainfall.Simulation` without sources) to step ``steps``, saving a frame every
    ``every`` steps and at the end as the run ``out``; what ``grainfall run`` does.

    ``overwrite`` replaces an existing run at ``out``, which is kept until the new one has
    committed its first frame. ``stop`` is asked after every stretch of steps, about
    :data:`STRETCH_SECONDS` apart whatever ``every`` is (Ctrl-C handling, say); when it
    answers true the current step is saved and recording ends.
    With an MPI communicator ``comm`` (every process calls this alike), a scene runs as a
    :class:`~grainfall.distributed.DistributedSimulation` and each process writes its layers.
    ``pictures``: pictures of the run follow (their kernels compile beside the run's on a
    machine's first run, :mod:`grainfall.warmup`).
    """
    if isinstance(source, Scene) and comm is not None:
        sim = DistributedSimulation.from_scene(source, backend=backend, seed=seed, comm=comm)
        scene, name, scene_dir = source.to_dict(), source.name, source.base_dir
    elif isinstance(source, Scene):
        sim = source.simulation(backend=backend, seed=seed)
        scene, name, scene_dir = source.to_dict(), source.name, source.base_dir
    elif isinstance(source, Simulation):
        if source.sources:
            raise InputError(
                "a simulation with emitters or drains cannot be resumed from its run: "
                "record its Scene instead"
            )
        sim, scene, name, scene_dir = source, None, "simulation", Path(".")
    else:
        raise InputError(f"record takes a Scene or a Simulation, got {type(source).__name__}")
    check_schedule(steps, every)
    attrs = run_attrs(name, scene, scene_dir, sim.seed, sim.backend_name, every, steps)
    warmup = _first_run_warmup(sim, pictures, progress) if comm is None else None
    if comm is None:
        writer = RunWriter.create(
            out, sim.shape, attrs, materials=sim.materials, overwrite=overwrite,
            first=(sim.t, sim.cells, sim.source_totals, sim.aux),
        )  # fmt: skip
    else:
        writer = PartWriter.create(
            out, sim.shape, attrs, materials=sim.materials, overwrite=overwrite,
            first=(sim.t, sim.local_cells(), sim.source_totals, sim.local_aux()), comm=comm,
            lo=sim.part.lo,
            chunk_layers=UNIT,
        )  # fmt: skip
    return _record_steps(sim, writer, steps, every, progress, stop, warmup)


def _first_run_warmup(sim, pictures: bool, progress: bool):
    """On a machine's first cpu run, say so, and compile the kernels of the passes and the
    pictures beside the run's own (a :class:`~grainfall.warmup.Warmup`; None otherwise)."""
    if sim.backend_name != "cpu":
        return None
    present = {i for i, count in enumerate(sim.counts().values()) if count}
    present |= {source.material for source in sim.sources if source.action == "emit"}
    if not cold(sim.rules, present):
        return None
    if progress:
        print(f"compiling the cpu kernels for this machine, once (about {FIRST_RUN_SECONDS} s;"
              " later runs start at once)", file=sys.stderr, flush=True)  # fmt: skip
    if os.environ.get("GRAINFALL_WARMUP") == "0":  # for measuring what the warm-up saves
        return None
    return Warmup(sim.materials.to_dict(), present, pictures)


def resume(
    path: str | Path,
    steps: int | None = None,
    backend: str = "auto",
    *,
    from_frame: int | None = None,
    progress: bool = True,
    stop: Callable[[], bool] | None = None,
    comm=None,
) -> Recording:
    """Continue the run at ``path`` bit for bit from its last frame (or from ``from_frame``,
    dropping the frames after it) to its target step, or to ``steps`` (which becomes the new
    target; it must lie beyond the frame resumed from). The seed, the schedule of frames and
    the emitters are the run's own; file paths of emitters resolve against the folder of the
    scene the run was made from. With an MPI communicator ``comm``, every process resumes
    its own layers (on any number of processes, whatever the run was made with, as far as
    the run's chunks of layers allow)."""
    if comm is not None:
        return _resume_distributed(path, steps, backend, from_frame, progress, stop, comm)
    total = _target(open_run(path), steps, from_frame)
    built = {}

    def build(run: Run, k: int) -> None:  # before any change: a refusal changes nothing
        sim = Simulation(
            run.frame(k), run.materials, backend=backend, seed=run.attrs["seed"],
            t=run.steps[k], sources=_flows(run).sources(),
            aux=run.aux(k) if run.has_aux else None,
        )  # fmt: skip
        sim.source_totals.update(run.source_totals[k])
        built["sim"] = sim

    writer, run = RunWriter.resume(path, from_frame, before_dropping=build)
    try:
        if total != run.attrs["steps"]:
            update_attrs(run.path, steps=total)
    except BaseException:
        writer.close()
        raise
    return _record_steps(built["sim"], writer, total, run.attrs["every"], progress, stop)


def _target(run: Run, steps: int | None, from_frame: int | None) -> int:
    """The step a resumed run goes to; checked against the frame it resumes from."""
    k = -1 if from_frame is None else from_frame
    resumed = run.steps[k] if run.steps and -len(run) <= k < len(run) else 0
    total = run.attrs["steps"] if steps is None else steps
    check_schedule(total, run.attrs["every"])
    if total < resumed:
        raise InputError(
            f"{run.path}: the frame resumed from is at step {resumed}, beyond --steps {total}"
        )
    return total


def _flows(run: Run):
    """The run's scene without its shapes (the frame holds the grid): its table, emitters
    and drains."""
    scene = {k: v for k, v in (run.attrs.get("scene") or {}).items() if k != "shapes"}
    scene.setdefault("grid", {"size": list(run.shape[::-1])})
    return Scene.from_dict(
        scene, name=str(run.path), base_dir=Path(run.attrs.get("scene_dir", "."))
    )


def _resume_distributed(path, steps, backend, from_frame, progress, stop, comm) -> Recording:
    """:func:`resume` on every process of ``comm``: rank 0 checks and holds the run; every
    process builds its part of the simulation from the frame resumed from; only then does
    rank 0 drop the frames after it."""
    resolve(backend)  # a backend missing here is refused before anything changes
    run = open_run(path)
    chunks = -(-run.shape[0] // run.chunk_layers)
    if comm.Get_size() > chunks:
        raise RunError(
            f"{run.path}: its frames are stored in {chunks} chunk(s) of {run.chunk_layers} "
            f"layers (a run made by one process has one), so it resumes on at most {chunks} "
            f"process(es), not {comm.Get_size()}"
        )
    held: dict[str, RunLock] = {}

    def check() -> tuple[int, int]:
        checked = open_run(path)
        held["lock"] = RunLock(checked.path)
        return resume_point(checked, from_frame), _target(checked, steps, from_frame)

    def change() -> None:
        checked = open_run(path)
        drop_after(checked, k)
        if total != checked.attrs["steps"]:
            update_attrs(checked.path, steps=total)

    try:
        k, total = on_root(comm, check)
        flows = _flows(run)
        sim = DistributedSimulation(
            run.shape, lambda lo, hi: run.layers(k, lo, hi), run.materials, backend=backend,
            seed=run.attrs["seed"], t=run.steps[k],
            sources=lambda lo, hi: flows.sources((lo, hi)), comm=comm, unit=run.chunk_layers,
            aux=(lambda lo, hi: run.layers(k, lo, hi, "aux")) if run.has_aux else None,
        )  # fmt: skip
        sim.source_totals = run.source_totals[k]
        on_root(comm, change)
    except BaseException:
        if "lock" in held:
            held["lock"].release()
        raise
    run = open_run(path)
    writer = PartWriter(run.path, run.steps, run.source_totals, run.checksums, comm,
                        sim.part.lo, lock=held.get("lock"),
                        aux_checksums=run.aux_checksums)  # fmt: skip
    return _record_steps(sim, writer, total, run.attrs["every"], progress, stop)


def _record_steps(sim, writer: RunWriter, total: int, every: int, progress, stop,
                  warmup=None) -> Recording:  # fmt: skip
    """Step to ``total``, saving every ``every`` steps, at the end and when ``stop()``
    (asked between stretches of steps, whose length follows the stepping's speed; the steps
    are the same however they are cut)."""
    try:
        # compile the backend's kernels on a tiny grid first: the time is the stepping's
        Simulation(np.zeros((2, 2, 2), np.uint8), sim.materials, backend=sim.backend_name).step(1)
        if warmup is not None:
            warmup.wait_for_passes()
        first, start, stopped = sim.t, time.perf_counter(), False
        cells = sim.shape[0] * sim.shape[1] * sim.shape[2]
        comm = getattr(writer, "comm", None)
        disable = None if progress and (comm is None or comm.Get_rank() == 0) else True
        with tqdm(
            total=total, initial=sim.t, unit="step", dynamic_ncols=True, disable=disable
        ) as bar:
            stretch = 1  # steps between two questions to stop(): about STRETCH_SECONDS
            while sim.t < total and not stopped:
                n = min(stretch, every - sim.t % every, total - sim.t)
                began = time.perf_counter()
                sim.step(n)
                took = time.perf_counter() - began
                bar.update(n)
                rate = bar.format_dict["rate"]
                if rate:
                    bar.set_postfix_str(f"{rate * cells:.3g} cell updates/s", refresh=False)
                stopped = bool(stop and stop())
                if comm is not None:  # every process stops at the same step, and agrees
                    flags = comm.allgather((stopped, took))
                    stopped, took = any(f for f, _ in flags), max(s for _, s in flags)
                if took < STRETCH_SECONDS / 2 and n == stretch:
                    stretch *= 2
                elif took > 2 * STRETCH_SECONDS:
                    stretch = max(1, stretch // 2)
                if sim.t % every == 0 or sim.t == total or stopped:
                    if comm is None:
                        writer.append(sim.t, sim.cells, sim.source_totals, sim.aux)
                    else:
                        writer.append(sim.t, sim.local_cells(), sim.source_totals, sim.local_aux())
        seconds = time.perf_counter() - start
    finally:
        writer.close()
        if warmup is not None:
            warmup.close()
    return Recording(writer.path, sim, first, seconds, stopped and sim.t < total)
