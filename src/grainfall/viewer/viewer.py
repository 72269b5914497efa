"""What a viewer shows and the commands it takes.

A viewer's *source* is a :class:`LiveSource` (a scene the server steps, from the first
streaming page on, in a thread under a lock) or a :class:`PlaybackSource` (a saved run); each
has its own commands. The :class:`Viewer` holds one of them.

Messages to the page, JSON text: ``{"type": "info", ...}`` once (mode, grid, materials,
backend, frames; :meth:`Viewer.info`), ``{"type": "stats", ...}`` a few times a second (step,
steps/s, counts, paused; :meth:`Viewer.stats`), ``{"type": "painted", ...}`` after a brush
stroke (with the step it was applied at). Frames go as binary messages (:mod:`.wire`).

Messages from the page are JSON text only, at most :data:`MAX_MESSAGE` bytes, each with a
known ``type`` and fields of the right type and range (:meth:`Viewer.validate`, against its
source's ``schema()``). Anything else is a :class:`BadMessage`, which closes that connection;
the simulation and other clients go on.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import render
from ..backends import cores
from ..core import MATERIAL_MASK, MAX_STEP
from ..errors import GrainfallError, InputError
from ..io.runs import Run, RunError, RunWriter, run_attrs, update_attrs
from ..scenes import Scene
from ..simulation import counts
from . import bundle
from .brush import brush_region, paint

log = logging.getLogger("grainfall.viewer")

MAX_MESSAGE = 1024
MAX_PENDING_STEPS = 10_000  # requested steps not yet run; more requests are not queued
MAX_BRUSH = 32
TOOLS = ("pour", "erase", "solid")
_REQUIRED = object()


class BadMessage(GrainfallError, ValueError):
    """A client message that closes its connection; the text is the logged reason."""


class SaveRefused(GrainfallError, ValueError):
    """A save that cannot be made; the page is told why, and the connection stays."""


class Colouring:
    """What a source's frames colour cells by: ``by``, one of ``choices``
    (:func:`grainfall.render.colourings`); but for "material" each frame's cells carry a shade
    of their speed or temperature in their high 5 bits (:func:`grainfall.render.shade_table`),
    which the page draws with that colouring's palette."""

    def __init__(self, materials) -> None:
        self.materials = materials
        self.choices = render.colourings(materials)
        self.by = "material"
        self._tables: dict[str, np.ndarray] = {}

    def schema(self) -> dict:
        return {"colour": {"by": (self.choices, None, None, _REQUIRED)}}

    def shade(self, ids: np.ndarray, aux: np.ndarray | None) -> np.ndarray:
        """``ids`` (``uint8`` material ids, any shape) with the shades of ``aux`` (their aux
        bytes, or None) in their high bits, in place; returns ``ids``."""
        if self.by != "material" and aux is not None:
            if self.by not in self._tables:
                self._tables[self.by] = render.shade_table(self.materials, self.by) << 3
            ids |= self._tables[self.by][ids, aux]
        return ids


class LiveSource:
    """A scene that the server steps: a stepping thread advances the simulation at full speed
    (or at a chosen rate) in stretches of about 10 ms (at least a step), and runs the commands
    that change the grid (paint, reset, step_to) between two stretches, so none waits longer
    than the stretch in progress. Snapshots for the frames are taken by the same thread."""

    mode = "live"

    def __init__(
        self, scene: Scene, backend: str = "auto", seed: int = 0, save_to: Path | None = None
    ) -> None:
        self.scene, self.backend, self.seed = scene, backend, seed
        self.save_to = save_to
        self._writer: RunWriter | None = None
        self._saved = 0  # frames saved to save_to
        self._last_saved = -1  # the step of the last of them
        self._save_lock = threading.Lock()
        self.sim = scene.simulation(backend=backend, seed=seed)
        self.materials = scene.materials
        self.colouring = Colouring(self.materials)
        self.shape = self.sim.shape
        self.lock = threading.Lock()
        self.version = 0  # bumped whenever the grid changes
        self.paused = False
        self.steps_per_second_limit: float | None = None
        self.rate = 0.0  # steps per second, measured by the stepping thread
        self._awake = 1.0  # the share of the grid awake (sparse stepping), at the last snapshot
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._pending_steps = 0
        self._commands: queue.SimpleQueue = queue.SimpleQueue()  # (work, future) to run
        self._snapshot_lock = threading.Lock()
        self._wanted = threading.Event()  # the broadcast waits for a snapshot
        self._fresh = threading.Event()  # the stepping thread took it: self._latest
        self._latest: tuple[int, int, int, np.ndarray] | None = None
        self._handed = -1  # the version of the snapshot last handed out
        self._thread = threading.Thread(
            target=self._step_loop, name="grainfall-stepper", daemon=True
        )
        self._bundle_lock = threading.Lock()
        self._bundle: dict[str, bytes] | None = None

    def schema(self) -> dict:
        nz, ny, nx = self.shape
        return {
            "pause": {}, "play": {}, "reset": {}, "save": {},
            "step": {"n": (int, 1, MAX_PENDING_STEPS, 1)},
            "step_to": {"t": (int, 0, 2**62, _REQUIRED)},
            "speed": {"steps_per_second": (float, MIN_SPEED, 1e7, None)},  # None: no limit
            "paint": {"x": (int, 0, nx - 1, _REQUIRED), "y": (int, 0, ny - 1, _REQUIRED),
                      "z": (int, 0, nz - 1, _REQUIRED), "radius": (int, 0, MAX_BRUSH, _REQUIRED),
                      "material": (int, 0, len(self.materials) - 1, _REQUIRED),
                      "tool": (TOOLS, None, None, _REQUIRED)},
            **self.colouring.schema(),
        }  # fmt: skip

    def bundle(self) -> dict[str, bytes]:
        """The scene's bundle, for pages that step it themselves (made on first request)."""
        with self._bundle_lock:
            if self._bundle is None:
                self._bundle = bundle.scene_files(self.scene, self.seed)
            return self._bundle

    def _command(self, work: Callable[[], Any]) -> Any:
        """``work()``'s result, run where the grid is: on the stepping thread, between two of
        its stretches (at once when it idles), or here under the lock while no thread steps.
        A command never waits for more than the stretch in progress."""
        if not self._thread.is_alive():
            with self.lock:
                return work()
        done: concurrent.futures.Future = concurrent.futures.Future()
        self._commands.put((work, done))
        self._wake.set()
        return done.result()

    def _run_commands(self) -> None:
        """Run the commands waiting (on the stepping thread)."""
        while not self._commands.empty():
            work, done = self._commands.get()
            try:
                with self.lock:
                    done.set_result(work())
            except BaseException as exc:
                done.set_exception(exc)

    def info(self) -> dict:
        return {"backend": self.sim.backend_name, "frames": None, "steps": None}

    def snapshot(self) -> tuple[int, int, int, np.ndarray]:
        """``(version, step, frame index, material ids)`` of the grid now. While it steps, the
        stepping thread takes it at the end of a stretch (a stretch of a large grid lasts a
        whole step: waiting for the lock would cost up to that again), and at once the next
        one, so a caller that asks again soon gets a newer grid without waiting."""
        while self._stepping():
            with self._snapshot_lock:
                latest = self._latest
                self._wanted.set()
                if latest is not None and latest[0] != self._handed:
                    self._handed = latest[0]
                    return latest
                self._fresh.clear()
            self._fresh.wait(0.05)
        with self.lock:
            self._wanted.clear()
            self._latest = self._take_snapshot()
            self._handed = self.version
            return self._latest

    def _stepping(self) -> bool:
        return self._thread.is_alive() and (not self.paused or self._pending_steps > 0)

    def _take_snapshot(self) -> tuple[int, int, int, np.ndarray]:
        """The snapshot, under the lock."""
        self._awake = self.sim.awake_fraction  # read here, under the lock, for stats
        ids = self.sim.cells  # a fresh copy: clear its tags in place
        ids &= MATERIAL_MASK
        aux = self.sim.aux if self.colouring.by != "material" else None  # a copy: only if shaded
        return self.version, self.sim.t, 0, self.colouring.shade(ids, aux)

    def stats(self) -> dict:
        return {
            "paused": self.paused,
            "steps_per_second": self.rate if not self.paused else 0.0,
            "frame": None,
            "limit": self.steps_per_second_limit,
            "awake": self._awake,
            "colour_by": self.colouring.by,
        }

    # --- stepping ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start stepping (once; a page that steps the scene itself never asks)."""
        with self._snapshot_lock:
            if self._thread.ident is None and not self._stop.is_set():
                self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()
            cores.share().limit(self._most_threads)  # what the process had before
        while not self._commands.empty():  # commands that came as it stopped
            self._commands.get()[1].set_exception(BadMessage("the viewer is stopping"))
        self.sim.close()
        self._close_run()

    def _step_loop(self) -> None:
        import numba

        # Leave one core to compressing frames and to the browser: on 2 cores this keeps the
        # page at 30 frames/s and costs the stepping almost nothing (they fight otherwise).
        self._most_threads = cores.share().most
        cores.share().limit(self._most_threads - 1)
        numba.set_num_threads(cores.share().threads())  # for backends that do not ask
        chunk, done, since = 1, 0, time.perf_counter()
        while not self._stop.is_set():
            self._run_commands()
            if self.paused and not self._pending_steps:
                self.rate = 0.0
                self._wake.wait(0.1)
                self._wake.clear()
                done, since = 0, time.perf_counter()
                continue
            start = time.perf_counter()
            with self.lock:
                # paused, requested steps go in the same short stretches: a flood of step
                # requests never holds the lock long enough to delay a paint
                if self.paused:
                    n = min(self._pending_steps, chunk)
                    self._pending_steps -= n
                else:
                    n, self._pending_steps = chunk, 0
                self.sim.step(n)
                self.version += 1
                if self._wanted.is_set():
                    with self._snapshot_lock:
                        self._wanted.clear()
                        self._latest = self._take_snapshot()
                        self._fresh.set()
            elapsed = time.perf_counter() - start
            # hold the lock ~10 ms at a time, so painting and frames never wait long
            chunk = max(1, min(4096, int(chunk * 0.010 / max(elapsed, 1e-6))))
            if not self.paused:
                done += n
                now = time.perf_counter()
                if now - since > 0.5:
                    self.rate = done / (now - since)
                    done, since = 0, now
                limit = self.steps_per_second_limit
                if limit:
                    chunk = max(1, min(chunk, int(limit / 20) or 1))
                    self._stop.wait(max(0.0, n / limit - elapsed))  # stop() ends the wait

    # --- commands ---------------------------------------------------------------------------

    def handle(self, message: dict) -> dict | None:
        """Apply a validated command; returns a reply for the sender, if any."""
        kind = message["type"]
        if kind == "pause":
            self.paused = True
        elif kind == "play":
            self.paused = False
            self._wake.set()
        elif kind == "step":
            self._pending_steps = min(MAX_PENDING_STEPS, self._pending_steps + message["n"])
            self._wake.set()
        elif kind == "step_to":
            self._command(lambda: self._step_to(message["t"]))
            self._wake.set()
        elif kind == "reset":
            self._command(self._reset)
        elif kind == "speed":
            self.steps_per_second_limit = message["steps_per_second"]
        elif kind == "colour":
            with self.lock:
                self.colouring.by = message["by"]
                self.version += 1  # every page gets the grid in its new colours
        elif kind == "save":
            grid = self._command(
                lambda: (self.sim.t, self.sim.cells, dict(self.sim.source_totals), self.sim.aux)
            )
            return self.save(*grid)
        elif kind == "paint":
            centre = (message["x"], message["y"], message["z"])
            changed, step = self._command(
                lambda: self._paint(centre, message["radius"], message["tool"], message["material"])
            )
            return {"type": "painted", "tool": message["tool"], "changed": changed,
                    "center": list(centre), "radius": message["radius"], "step": step}  # fmt: skip
        return None

    def _step_to(self, t: int) -> None:
        self.paused = True
        if t < self.sim.t:
            self._reset()
        ahead = t - self.sim.t
        if ahead > MAX_PENDING_STEPS:
            raise BadMessage(f"step_to.t: at most {MAX_PENDING_STEPS} steps ahead")
        self._pending_steps = ahead
        self.version += 1  # the page waits for a frame of that step, even this one

    def _paint(self, centre, radius: int, tool: str, material: int) -> tuple[int, int]:
        """``(cells changed, step)`` of a brush stroke."""
        region, mask = brush_region(self.shape, centre, radius)
        block = self.sim.get_region(region)
        changed = paint(block, mask, tool, material)
        if changed:
            self.sim.set_region(region, block)
            self.version += 1
        return changed, self.sim.t

    def save(
        self, t: int, cells: np.ndarray, totals: dict[str, int], aux: np.ndarray | None = None
    ) -> dict:
        """Append the grid of step ``t`` (``uint8``, the scene's shape, tags included), the
        source totals and, with momentum, the aux bytes (``uint8``, the grid's shape) to the
        run at :attr:`save_to`, made at the first save; the reply for the page. A step must
        come after the last saved one (a run goes forward)."""
        if self.save_to is None:
            return {"type": "error", "message": "this viewer saves nothing (start it with --out)"}
        if not 0 <= t <= MAX_STEP:
            raise SaveRefused(f"step {t} is beyond what a run holds (0..2**62)")
        with self._save_lock:
            if self._writer is None:
                if self.save_to.exists():
                    raise SaveRefused(f"{self.save_to} exists: start the viewer with another --out")
                attrs = run_attrs(self.scene.name, self.scene.to_dict(), self.scene.base_dir,
                                  self.seed, "viewer", SAVE_EVERY, t)  # fmt: skip
                try:
                    self._writer = RunWriter.create(
                        self.save_to, self.shape, attrs, materials=self.materials,
                        first=(t, cells, totals, aux),
                    )  # fmt: skip
                except (RunError, OSError) as exc:
                    raise SaveRefused(_write_failure(self.save_to, exc)) from None
            else:
                last = self._last_saved
                if t <= last:
                    raise SaveRefused(f"step {t} is not after step {last}, saved last: a run "
                                      "goes forward (reset, then step past it)")  # fmt: skip
                try:
                    self._writer.append(t, cells, totals, aux)
                    self._writer.commit_now()
                except (RunError, OSError) as exc:
                    raise SaveRefused(_write_failure(self.save_to, exc)) from None
            self._last_saved, self._saved = t, self._saved + 1
            return {"type": "saved", "step": t, "frame": self._saved - 1,
                    "path": str(self.save_to)}  # fmt: skip

    def _close_run(self) -> None:
        """Commit the frames saved, and make the last one the run's target step (a run
        that could not be written keeps the frames committed before, with a warning)."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.close()
                update_attrs(self.save_to, steps=self._last_saved)
            except (RunError, OSError) as exc:
                log.warning("viewer: %s", _write_failure(self.save_to, exc))

    def _reset(self) -> None:
        old = self.sim
        self.sim = self.scene.simulation(backend=self.backend, seed=self.seed)
        old.close()
        self._pending_steps = 0
        self.version += 1


def _write_failure(path: Path, exc: BaseException) -> str:
    """One line for a save that the disk refused."""
    reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    return f"the run {path} cannot be written: {reason}"


class PlaybackSource:
    """A saved run, shown a frame at a time; the page asks for each frame (``seek``)."""

    mode = "playback"

    def __init__(self, run: Run) -> None:
        self.run = run
        self.materials = run.materials
        self.colouring = Colouring(self.materials)
        self.shape = run.shape
        self.lock = threading.Lock()
        self.version = 0
        self.paused = True
        damaged = [k for k, _ in run.check()]
        intact = sorted(set(range(len(run))) - set(damaged))
        if not intact:
            raise InputError(f"{run.path}: no frame of the run reads back intact")
        if damaged:
            log.warning("viewer: %s: frames %s are missing or damaged; the viewer refuses "
                        "them", run.path, ", ".join(map(str, damaged)))  # fmt: skip
        self.frame_index = intact[0]

    def schema(self) -> dict:
        return {"pause": {}, "play": {}, "seek": {"frame": (int, 0, len(self.run) - 1, _REQUIRED)},
                **self.colouring.schema()}  # fmt: skip

    def info(self) -> dict:
        return {"backend": self.run.attrs.get("backend"), "frames": len(self.run),
                "steps": self.run.steps}  # fmt: skip

    def snapshot(self) -> tuple[int, int, int, np.ndarray]:
        with self.lock:
            k = self.frame_index
            shaded = self.colouring.by != "material" and self.run.has_aux
            aux = self.run.aux(k) if shaded else None
            ids = self.colouring.shade(self.run.frame(k) & MATERIAL_MASK, aux)
            return self.version, self.run.steps[k], k, ids

    def stats(self) -> dict:
        return {"paused": True, "steps_per_second": 0.0, "frame": self.frame_index,
                "limit": None, "awake": None, "colour_by": self.colouring.by}  # fmt: skip

    def start(self) -> None:
        """Nothing to start: frames are read when asked for."""

    def stop(self) -> None:
        """Nothing to stop."""

    def handle(self, message: dict) -> dict | None:
        if message["type"] == "colour":
            with self.lock:
                self.colouring.by = message["by"]
                self.version += 1
        if message["type"] == "seek":
            try:
                self.run.frame(message["frame"])
            except RunError as exc:  # a damaged frame: say so, and keep showing the last one
                log.warning("viewer: %s", exc)
                return {"type": "error", "message": str(exc)}
            with self.lock:
                self.frame_index = message["frame"]
                self.version += 1
        return None


#: Commands only one kind of source takes, and what the other kind says of them.
_LIVE_ONLY = {"step", "step_to", "reset", "speed", "paint", "save"}
_PLAYBACK_ONLY = {"seek"}


class Viewer:
    """What the page shows: a source (a live scene or a saved run), its commands and frames.

    Args:
        source: a :class:`~grainfall.scenes.Scene` to step, or a saved
            :class:`~grainfall.io.runs.Run` to play back.
        backend, seed: for a scene's simulation.
        fps: the most frames a second sent to each streaming page.
        save_to: where pages save a live scene's frames, as a run (made at the first save);
            None: the page cannot save.
    """

    def __init__(
        self,
        source: Scene | Run,
        backend: str = "auto",
        seed: int = 0,
        fps: float = 30.0,
        save_to: str | Path | None = None,
    ) -> None:
        if isinstance(source, Scene):
            self.source = LiveSource(source, backend, seed, Path(save_to) if save_to else None)
        else:
            self.source = PlaybackSource(source)
        self.fps = fps
        self.materials = self.source.materials
        self.shape = self.source.shape
        self._counts: tuple[float, dict[str, int]] | None = None  # (when, counts)

    @property
    def version(self) -> int:
        return self.source.version

    def info(self) -> dict:
        nz, ny, nx = self.shape
        return {
            "type": "info",
            "mode": self.source.mode,
            "grid": [nx, ny, nz],
            "materials": bundle.materials_json(self.materials),
            "colourings": bundle.colourings_json(self.materials),
            "max_brush": MAX_BRUSH,
            **self.source.info(),
        }

    def snapshot(self) -> tuple[int, int, int, np.ndarray]:
        """``(version, step, frame index, material ids)`` of what the page shows now."""
        return self.source.snapshot()

    def stats(self, cells: np.ndarray, step: int) -> dict:
        """The stats message for a snapshot; the counts are counted again at most once a
        second (a whole pass over the grid, which the stepping would feel at 256^3)."""
        stats = {"type": "stats", "step": step, **self.source.stats()}
        stats["cell_updates_per_second"] = stats["steps_per_second"] * cells.size
        now = time.monotonic()
        # paused (a saved run too), a paint or a seek shows in the counts at once
        if self._counts is None or now - self._counts[0] >= COUNTS_EVERY or self.source.paused:
            self._counts = (now, counts(cells, self.materials))
        stats["counts"] = self._counts[1]
        return stats

    def start(self) -> None:
        self.source.start()

    def stop(self) -> None:
        self.source.stop()

    def handle(self, message: dict) -> dict | None:
        """Apply a validated command; returns a reply for the sender, if any."""
        self._refuse_other_modes(message["type"])
        return self.source.handle(message)

    def _refuse_other_modes(self, kind: str) -> None:
        if self.source.mode == "live" and kind in _PLAYBACK_ONLY:
            raise BadMessage(f"{kind} is for saved runs")
        if self.source.mode == "playback" and kind in _LIVE_ONLY:
            raise BadMessage(f"{kind} needs a live simulation, this is a saved run")

    def validate(self, text: object) -> dict:
        """The command in ``text``, or :class:`BadMessage` naming what is wrong."""
        if not isinstance(text, str):
            raise BadMessage("binary messages are not accepted")
        if len(text) > MAX_MESSAGE:
            raise BadMessage(f"message of {len(text)} bytes, over {MAX_MESSAGE}")
        try:
            message = json.loads(text)
        except ValueError:
            raise BadMessage("not JSON") from None
        if not isinstance(message, dict):
            raise BadMessage("not a JSON object")
        kind = message.get("type")
        # field -> (int | float | a tuple of choices, lowest, highest, default or _REQUIRED)
        schema = self.source.schema()
        if isinstance(kind, str) and kind not in schema:
            self._refuse_other_modes(kind)
        if not isinstance(kind, str) or kind not in schema:
            raise BadMessage(f"unknown message type {kind!r}"[:120])
        fields = schema[kind]
        unknown = set(message) - set(fields) - {"type"}
        if unknown:
            raise BadMessage(f"{kind}: unknown field(s) {', '.join(sorted(unknown))}")
        for name, (expected, lo, hi, default) in fields.items():
            if name not in message and default is not _REQUIRED:
                message[name] = default
                continue
            value = message.get(name)
            if isinstance(expected, tuple):
                if value not in expected:
                    raise BadMessage(f"{kind}.{name}: expected one of {', '.join(expected)}")
                continue
            if value is None and default is None:
                continue
            number = isinstance(value, int | float if expected is float else int)
            if isinstance(value, bool) or not number or not lo <= value <= hi:
                raise BadMessage(f"{kind}.{name}: expected a number in [{lo}, {hi}], got {value!r}")
        return message


#: The schedule of a run saved from the page, which ``grainfall run --resume`` follows.
SAVE_EVERY = 25

#: Seconds between two counts of a running grid's materials for the stats.
COUNTS_EVERY = 1.0

#: The slowest speed limit a client may ask for, in steps per second: one step every 10 s.
MIN_SPEED = 0.1
