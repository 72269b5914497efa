"""The viewer's server: serves the page, and steps a simulation (or plays a saved run) for
pages that stream it.

One aiohttp application serves the package's page (``/`` and the files of
:func:`grainfall.viewer.bundle.page_files`: HTML, CSS, ES modules, GLSL, the shaders; nothing
else), ``/manifest.json``, a live scene's bundle (:data:`grainfall.viewer.bundle.SCENE_FILES`:
a page with WebGPU steps the scene itself from them, and the server does nothing more for it)
and a WebSocket at ``/ws`` for pages that stream.

A viewer's *source* is a :class:`LiveSource` (a scene the server steps, from the first
streaming page on, in a thread under a lock) or a :class:`PlaybackSource` (a saved run); each
has its own commands. A broadcast task offers each streaming client the newest grid at most
``fps`` times a second, so drawing never waits for stepping.

Messages to the page:

* text, JSON: ``{"type": "info", ...}`` once (mode, grid, materials, backend, frames),
  ``{"type": "stats", ...}`` a few times a second (step, steps/s, counts, paused),
  ``{"type": "painted", ...}`` after a brush stroke (with the step it was applied at);
* binary: a frame, a 32-byte little-endian header -- magic, u32 sequence number, u64 step,
  u32 nx, ny, nz, u32 frame index (playback) -- then, for magic ``b"GF01"``, the grid's
  material ids (``uint8``, C order ``(nz, ny, nx)``) as one zstd frame of RLE and raw blocks
  (:mod:`grainfall.io.zstd`: ~1 ms for 2 MiB where zlib takes ~9, and simple enough that the
  page decodes it itself); for ``b"GFD1"`` (a delta, sent where it is smaller), u32 ``k``,
  ``k`` runs of changed layers as u32 ``lo, hi``, and the XOR of those layers with the frame
  that client received last, run after run, encoded the same way (nothing where ``k == 0``:
  no cell changed).

Messages from the page are JSON text only, at most :data:`MAX_MESSAGE` bytes and
:data:`MAX_RATE` a second, each with a known ``type`` and fields of the right type and range.
Anything else closes that connection (the reason is logged); the simulation and other clients
go on.

Only pages the server itself served may talk to it: a request whose ``Host`` header is not the
server's address (DNS rebinding) and a WebSocket whose ``Origin`` is another site (or
``null``) are refused with 403. Each client has its own sender holding only the newest frame,
so a client that reads slowly (or never) gets fewer frames and delays nobody else.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import queue
import struct
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..backends import cores
from ..core import MATERIAL_MASK, MAX_STEP, check_grid
from ..errors import GrainfallError, InputError
from ..io import zstd
from ..io.runs import Run, RunError, RunWriter, run_attrs, update_attrs
from ..scenes import Scene
from ..simulation import counts
from . import bundle
from .brush import brush_region, paint

log = logging.getLogger("grainfall.viewer")


class _MalformedRequests(logging.Filter):
    """Turns aiohttp's traceback for a request it could not parse (no Host, a line over its
    limit, bytes that are not HTTP) into one line: the client already got its 400."""

    def filter(self, record: logging.LogRecord) -> bool:
        from aiohttp.http_exceptions import HttpProcessingError

        error = record.exc_info[1] if record.exc_info else None
        if isinstance(error, HttpProcessingError):
            first = (str(error.message) or type(error).__name__).splitlines()[0][:200]
            record.msg, record.args = "viewer: a malformed request: %s", (first,)
            record.exc_info = record.exc_text = None
            record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


MAX_MESSAGE = 1024
MAX_RATE = 120.0  # messages per second a client may send (a burst of as many is allowed)
MAX_PENDING_STEPS = 10_000  # requested steps not yet run; more requests are not queued
MAX_BRUSH = 32
CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css",
                 ".json": "application/json", ".wgsl": "text/wgsl", ".vert": "text/plain",
                 ".frag": "text/plain", ".gz": "application/octet-stream"}  # fmt: skip
TOOLS = ("pour", "erase", "solid")
_REQUIRED = object()


class BadMessage(GrainfallError, ValueError):
    """A client message that closes its connection; the text is the logged reason."""


class SaveRefused(GrainfallError, ValueError):
    """A save that cannot be made; the page is told why, and the connection stays."""


@dataclass(eq=False)
class _Client:
    """One connection: its rate limit, and the one task that writes to it, which sends every
    reply in order but holds only the newest frame and stats, so a slow reader never holds up
    the broadcast (or other clients). Frames are encoded here, against the frame this client
    last received (a delta where that is smaller)."""

    ws: Any
    encoder: concurrent.futures.Executor  # where frames are encoded
    sent_version: int = -1  # the grid version of the newest frame handed to the sender
    tokens: float = MAX_RATE
    last: float = field(default_factory=time.monotonic)
    frame: tuple | None = None  # (sequence, step, frame index, cells) not sent yet
    base: np.ndarray | None = None  # the cells of the last frame sent
    text: str | None = None
    replies: list[str] = field(default_factory=list)
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    def reply(self, text: str) -> None:
        """Queue a reply to this client (replies are never dropped)."""
        self.replies.append(text)
        self.ready.set()

    def offer_frame(self, frame: tuple, version: int) -> None:
        """Hand the sender a frame, replacing one it has not sent yet."""
        self.frame, self.sent_version = frame, version
        self.ready.set()

    def offer_text(self, text: str) -> None:
        """Hand the sender stats, replacing those it has not sent yet."""
        self.text = text
        self.ready.set()

    async def pump(self) -> None:
        """Send what the offers leave, newest only, until the connection ends; replies go
        out even while a frame is being encoded."""
        loop = asyncio.get_running_loop()
        try:
            while not self.ws.closed:
                await self.ready.wait()
                self.ready.clear()
                await self._send_replies()
                text, frame, self.text, self.frame = self.text, self.frame, None, None
                if text is not None:
                    await self.ws.send_str(text)
                if frame is not None:
                    encoding = loop.run_in_executor(self.encoder, encode_update, *frame, self.base)
                    while not encoding.done():
                        offered = asyncio.ensure_future(self.ready.wait())
                        try:
                            await asyncio.wait({encoding, offered}, return_when="FIRST_COMPLETED")
                        finally:
                            offered.cancel()
                        await self._send_replies()
                    await self.ws.send_bytes(encoding.result())
                    self.base = frame[3]
        except (ConnectionError, RuntimeError) as exc:
            log.info("viewer: dropping a client: %s", exc)
        except Exception:  # a fault of ours: say so, and close rather than go silent
            log.exception("viewer: the sender of a client failed")
            await self.ws.close(code=1011)

    async def _send_replies(self) -> None:
        replies, self.replies = self.replies, []
        for reply in replies:
            await self.ws.send_str(reply)

    def allow(self) -> bool:
        now = time.monotonic()
        self.tokens = min(MAX_RATE, self.tokens + (now - self.last) * MAX_RATE)
        self.last = now
        self.tokens -= 1.0
        return self.tokens >= 0.0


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
        return self.version, self.sim.t, 0, ids

    def stats(self) -> dict:
        return {
            "paused": self.paused,
            "steps_per_second": self.rate if not self.paused else 0.0,
            "frame": None,
            "limit": self.steps_per_second_limit,
            "awake": self._awake,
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
        elif kind == "save":
            grid = self._command(lambda: (self.sim.t, self.sim.cells, dict(self.sim.source_totals)))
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

    def save(self, t: int, cells: np.ndarray, totals: dict[str, int]) -> dict:
        """Append the grid of step ``t`` (``uint8``, the scene's shape, tags included) and the
        source totals to the run at :attr:`save_to`, made at the first save; the reply for
        the page. A step must come after the last saved one (a run goes forward)."""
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
                        first=(t, cells, totals),
                    )  # fmt: skip
                except (RunError, OSError) as exc:
                    raise SaveRefused(_write_failure(self.save_to, exc)) from None
            else:
                last = self._last_saved
                if t <= last:
                    raise SaveRefused(f"step {t} is not after step {last}, saved last: a run "
                                      "goes forward (reset, then step past it)")  # fmt: skip
                try:
                    self._writer.append(t, cells, totals)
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
        return {"pause": {}, "play": {}, "seek": {"frame": (int, 0, len(self.run) - 1, _REQUIRED)}}

    def info(self) -> dict:
        return {"backend": self.run.attrs.get("backend"), "frames": len(self.run),
                "steps": self.run.steps}  # fmt: skip

    def snapshot(self) -> tuple[int, int, int, np.ndarray]:
        with self.lock:
            k = self.frame_index
            return self.version, self.run.steps[k], k, self.run.frame(k) & MATERIAL_MASK

    def stats(self) -> dict:
        return {"paused": True, "steps_per_second": 0.0, "frame": self.frame_index,
                "limit": None, "awake": None}  # fmt: skip

    def start(self) -> None:
        """Nothing to start: frames are read when asked for."""

    def stop(self) -> None:
        """Nothing to stop."""

    def handle(self, message: dict) -> dict | None:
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


def encode_frame(sequence: int, step: int, frame: int, cells: np.ndarray) -> bytes:
    """A full frame message (see the module docstring)."""
    return _header(b"GF01", sequence, step, frame, cells.shape) + zstd.encode(
        np.ascontiguousarray(cells, dtype=np.uint8)
    )


def encode_update(
    sequence: int, step: int, frame: int, cells: np.ndarray, base: np.ndarray | None
) -> bytes:
    """The smaller of a full frame of ``cells`` and a delta from ``base`` (the frame the
    client holds; None or another shape: a full frame)."""
    if base is None or base.shape != cells.shape:
        return encode_frame(sequence, step, frame, cells)
    runs = _changed_runs(base, cells)
    delta = _header(b"GFD1", sequence, step, frame, cells.shape)
    delta += struct.pack(f"<I{2 * len(runs)}I", len(runs), *(z for run in runs for z in run))
    if runs:  # else the grid is as the client has it: the delta is the header alone
        xor = np.concatenate([np.bitwise_xor(base[lo:hi], cells[lo:hi]) for lo, hi in runs])
        delta += zstd.encode(xor)
    if len(delta) <= _SMALL_DELTA:
        return delta
    full = encode_frame(sequence, step, frame, cells)
    return delta if len(delta) < len(full) else full


#: A delta this small (bytes) is sent without encoding the full frame to compare.
_SMALL_DELTA = 1024
#: Runs of changed layers closer than this are sent as one (fewer, longer texture uploads).
_RUN_GAP = 4


def _changed_runs(base: np.ndarray, cells: np.ndarray) -> list[tuple[int, int]]:
    """The runs ``(lo, hi)`` of layers in which ``cells`` differ from ``base``, compared a word
    at a time; runs less than :data:`_RUN_GAP` layers apart are joined."""
    nz = cells.shape[0]
    base, cells = base.reshape(nz, -1), cells.reshape(nz, -1)
    if cells.shape[1] % 8 == 0:
        base, cells = base.view(np.uint64), cells.view(np.uint64)
    changed = np.flatnonzero((base != cells).any(axis=1))
    runs: list[tuple[int, int]] = []
    for z in changed.tolist():
        if runs and z - runs[-1][1] < _RUN_GAP:
            runs[-1] = (runs[-1][0], z + 1)
        else:
            runs.append((z, z + 1))
    return runs


def _header(magic: bytes, sequence: int, step: int, frame: int, shape) -> bytes:
    nz, ny, nx = shape
    return magic + struct.pack("<IQIIII", sequence, step, nx, ny, nz, frame)


def _save_headers(headers, materials) -> tuple[int, dict[str, int]]:
    """The step and source totals of a save request, or ValueError naming what is wrong."""
    step = headers.get("X-Grainfall-Step", "")
    if not (step.isascii() and step.isdigit()) or len(step) > 19 or int(step) > MAX_STEP:
        raise ValueError(f"X-Grainfall-Step: expected a step in 0..2**62, got {step[:40]!r}")
    try:
        totals = json.loads(headers.get("X-Grainfall-Totals", "{}"))
    except (ValueError, RecursionError):  # nested deeper than the parser goes
        raise ValueError("X-Grainfall-Totals: not JSON") from None
    names = set(materials.names)
    if not isinstance(totals, dict) or not all(
        k in names and isinstance(v, int) and not isinstance(v, bool) and abs(v) <= MAX_STEP
        for k, v in totals.items()
    ):
        raise ValueError("X-Grainfall-Totals: expected counts (integers) by material name")
    return int(step), totals


def _grid_from_gzip(body: bytes, shape: tuple[int, int, int], materials) -> np.ndarray:
    """The grid in a gzipped body, inflated no further than the grid's size."""
    size = int(np.prod(shape))
    inflate = zlib.decompressobj(wbits=31)
    try:
        raw = inflate.decompress(body, size + 1)
    except zlib.error:
        raise ValueError("the body is not gzip") from None
    if len(raw) != size or inflate.unconsumed_tail or not inflate.eof:
        raise ValueError(f"the body holds {len(raw)}+ bytes, not the grid's {size}")
    cells = np.frombuffer(raw, np.uint8).reshape(shape)
    return check_grid(cells.copy(), len(materials), "the saved grid")


def _one_numba_thread() -> None:
    import numba

    numba.set_num_threads(1)


async def _no_content(request):
    from aiohttp import web

    return web.Response(status=204)


class ViewerServer:
    """Runs a :class:`Viewer` behind an aiohttp application on ``host:port`` (0: any port)."""

    def __init__(self, viewer: Viewer, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.viewer, self.host, self.port = viewer, host, port
        self.clients: set[_Client] = set()
        self._runner = None
        # one thread, and one numba thread in it: the stepping thread leaves one core to
        # frames and the browser, and a second encoding thread would spin against it
        self._encoder = concurrent.futures.ThreadPoolExecutor(
            1, "grainfall-encode", initializer=_one_numba_thread
        )

    def app(self):
        from aiohttp import web

        nz, ny, nx = self.viewer.shape
        # a saved grid comes gzipped: at most a little more than the grid itself
        app = web.Application(
            middlewares=[self._same_origin_only()], client_max_size=nz * ny * nx + 2**20
        )
        files = bundle.page_files()
        app.router.add_get("/", self._file(files["index.html"], "index.html"))
        for name, body in files.items():
            app.router.add_get(f"/{name}", self._file(body, name))
        has_scene = self.viewer.source.mode == "live"
        saves = self.viewer.source.mode == "live" and self.viewer.source.save_to is not None
        manifest = bundle.manifest("server", "scene" if has_scene else None, saves=saves)
        app.router.add_get("/manifest.json", self._file(manifest, "manifest.json"))
        if has_scene:
            for name in bundle.SCENE_FILES:
                app.router.add_get(f"/{name}", self._bundle_file(name))
        if saves:
            app.router.add_post("/save", self._save)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/favicon.ico", _no_content)
        return app

    def _same_origin_only(self):
        """Middleware refusing requests not meant for this server (DNS rebinding: a foreign
        ``Host``) and WebSockets opened by other sites (a foreign or ``null`` ``Origin``)."""
        from aiohttp import web

        @web.middleware
        async def check(request, handler):
            host = request.headers.get("Host", "")
            if not self._is_own_host(host):
                log.warning("viewer: refused a request for host %r", host)
                raise web.HTTPForbidden(text="this viewer serves only its own address")
            origin = request.headers.get("Origin")
            if origin is not None and origin != f"http://{host}":
                log.warning("viewer: refused a request from origin %r", origin)
                raise web.HTTPForbidden(text="this viewer talks only to its own page")
            return await handler(request)

        return check

    def _is_own_host(self, host: str) -> bool:
        """Whether a ``Host`` header names this server: a loopback name (or the address it
        listens on) with its port; any name when it listens on every address."""
        name, _, port = host.rpartition(":")
        if not name or port != str(self.port):
            return False
        if self.host in ("0.0.0.0", "::", ""):
            return True
        return name.strip("[]") in {"127.0.0.1", "localhost", "::1", self.host.strip("[]")}

    def _file(self, body: bytes, name: str):
        from aiohttp import web

        content_type = CONTENT_TYPES[Path(name).suffix]

        async def handler(request):
            return web.Response(body=body, content_type=content_type,
                                headers={"Cache-Control": "no-store"})  # fmt: skip

        return handler

    def _bundle_file(self, name: str):
        """A file of the live scene's bundle, made on the first request for any of them."""
        from aiohttp import web

        async def handler(request):
            files = await asyncio.get_running_loop().run_in_executor(
                None, self.viewer.source.bundle
            )
            return web.Response(body=files[name], content_type=CONTENT_TYPES[Path(name).suffix],
                                headers={"Cache-Control": "no-store"})  # fmt: skip

        return handler

    async def _save(self, request):
        """A page that steps the scene itself saves its grid: the body is the grid (``uint8``,
        C order ``(nz, ny, nx)``, tags included), gzipped; headers ``X-Grainfall-Step`` and
        ``X-Grainfall-Totals`` (JSON: the sources' totals by material name). A bad request
        gets 400 and a one-line reason, a save that cannot be made 409."""
        from aiohttp import web

        try:
            t, totals = _save_headers(request.headers, self.viewer.materials)
            cells = _grid_from_gzip(await request.read(), self.viewer.shape, self.viewer.materials)
        except ValueError as exc:
            log.warning("viewer: refused a save: %s", exc)
            return web.Response(status=400, text=str(exc))
        loop = asyncio.get_running_loop()
        try:
            reply = await loop.run_in_executor(None, self.viewer.source.save, t, cells, totals)
        except SaveRefused as exc:
            log.warning("viewer: refused a save: %s", exc)
            return web.Response(status=409, text=str(exc))
        return web.json_response(reply)

    async def start(self) -> str:
        """Start serving; returns the page's address."""
        from aiohttp import web

        server_log = logging.getLogger("aiohttp.server")
        if not any(isinstance(f, _MalformedRequests) for f in server_log.filters):
            server_log.addFilter(_MalformedRequests())
        self._runner = web.AppRunner(self.app(), handle_signals=False, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            self.viewer.stop()
            raise InputError(
                f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}"
                " (is another viewer running? --port 0 picks a free port)"
            ) from None
        self.port = site._server.sockets[0].getsockname()[1]
        self._broadcast_task = asyncio.get_running_loop().create_task(self._broadcast())
        return f"http://{self.host}:{self.port}/"

    async def stop(self) -> None:
        self._broadcast_task.cancel()
        for client in list(self.clients):
            await client.ws.close()
        await self._runner.cleanup()
        self.viewer.stop()
        self._encoder.shutdown(wait=True)

    def start_in_thread(self) -> str:
        """Serve from a background thread (for notebooks and tests); returns the address."""
        self._loop = asyncio.new_event_loop()
        started: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            asyncio.set_event_loop(self._loop)
            try:
                started.set_result(self._loop.run_until_complete(self.start()))
            except BaseException as exc:
                started.set_exception(exc)
                return
            self._loop.run_forever()

        self._thread = threading.Thread(target=run, name="grainfall-viewer", daemon=True)
        self._thread.start()
        return started.result(timeout=60)

    def stop_thread(self) -> None:
        """Stop a server started with :meth:`start_in_thread`."""
        asyncio.run_coroutine_threadsafe(self.stop(), self._loop).result(timeout=30)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=30)

    async def _websocket(self, request):
        from aiohttp import WSMsgType, web

        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=30)
        await ws.prepare(request)
        client = _Client(ws, self._encoder)
        self.clients.add(client)
        self.viewer.start()  # a streaming page: the server steps from now on
        peer = request.remote
        loop = asyncio.get_running_loop()
        sender = loop.create_task(client.pump())
        try:
            client.reply(json.dumps(self.viewer.info()))
            async for msg in ws:
                if msg.type == WSMsgType.ERROR:
                    log.warning("viewer: closing %s: %s", peer, ws.exception())
                    break
                try:
                    if not client.allow():
                        raise BadMessage(f"more than {MAX_RATE:.0f} messages a second")
                    command = self.viewer.validate(msg.data)
                    # off the event loop: a command waits for the stretch of steps under way
                    try:
                        reply = await loop.run_in_executor(None, self.viewer.handle, command)
                    except SaveRefused as exc:
                        reply = {"type": "error", "message": str(exc)}
                except BadMessage as exc:
                    log.warning("viewer: closing %s: %s", peer, exc)
                    await ws.close(code=1008, message=str(exc)[:120].encode())
                    break
                if reply is not None:
                    client.reply(json.dumps(reply))
            if ws.close_code == 1009:
                log.warning("viewer: closed %s: message over %d bytes", peer, MAX_MESSAGE)
        finally:
            self.clients.discard(client)
            sender.cancel()
        return ws

    async def _broadcast(self) -> None:
        """Offer the newest frame to each client that lacks it, and stats, ``fps`` times a
        second; an error in one round is logged and the next round goes on."""
        loop = asyncio.get_running_loop()
        sequence, last_stats = 0, 0.0
        tick = time.monotonic()
        while True:
            tick = max(tick + 1.0 / self.viewer.fps, time.monotonic())
            await asyncio.sleep(tick - time.monotonic())
            if not self.clients:
                continue
            try:
                version = self.viewer.version
                stale = [c for c in self.clients if c.sent_version != version]
                now = time.monotonic()
                if not stale and now - last_stats <= 0.25:
                    continue
                version, step, frame, cells = await loop.run_in_executor(None, self.viewer.snapshot)
                if stale:
                    sequence += 1
                    for client in stale:
                        client.offer_frame((sequence, step, frame, cells), version)
                if now - last_stats > 0.25:
                    last_stats = now
                    stats = await loop.run_in_executor(None, self.viewer.stats, cells, step)
                    text = json.dumps(stats)
                    for client in list(self.clients):
                        client.offer_text(text)
            except Exception:  # never let one bad round stop the frames of every client
                log.exception("viewer: a broadcast round failed")


def serve(source: Scene | Run, backend: str = "auto", host: str = "127.0.0.1",
          port: int = 8765, seed: int = 0, save_to: Path | None = None) -> None:  # fmt: skip
    """Serve until Ctrl-C, printing the address; pages save a scene's frames to ``save_to``."""
    viewer = Viewer(source, backend=backend, seed=seed, save_to=save_to)
    server = ViewerServer(viewer, host, port)

    async def main():
        address = await server.start()
        print(f"grainfall viewer: {address} (Ctrl-C to stop)", flush=True)
        if save_to is not None and viewer.source.mode == "live":
            print(f"the page's Save button adds frames to {save_to}", flush=True)
        try:
            await asyncio.Event().wait()
        finally:
            await server.stop()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        print("viewer stopped")
