"""The viewer's server: steps a simulation (or plays a saved run) and streams it to pages.

One aiohttp application serves the package's own static files (``/``, ``/viewer.js``,
``/viewer.css``; nothing else) and a WebSocket at ``/ws``. A stepping thread advances the
simulation at full speed (or at a chosen rate) under a lock; a broadcast task sends each
client the newest grid at most ``fps`` times a second, so drawing never waits for stepping.

Messages to the page:

* text, JSON: ``{"type": "info", ...}`` once (mode, grid, materials, backend, frames),
  ``{"type": "stats", ...}`` a few times a second (step, steps/s, counts, paused),
  ``{"type": "painted", ...}`` after a brush stroke (with the step it was applied at);
* binary: a frame, a 32-byte little-endian header -- ``b"GF01"``, u32 sequence number,
  u64 step, u32 nx, ny, nz, u32 frame index (playback) -- then the grid's material ids
  (``uint8``, C order ``(nz, ny, nx)``) as one zstd frame of RLE and raw blocks
  (:mod:`grainfall.io.zstd`: ~1 ms for 2 MiB where zlib takes ~9, and simple enough that the
  page decodes it itself).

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
import contextlib
import importlib.resources
import json
import logging
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..backends import cores
from ..core import MATERIAL_MASK, SOLID_ID, VOID_ID
from ..errors import GrainfallError, InputError
from ..io import zstd
from ..io.runs import Run, RunError
from ..scenes import Scene
from ..simulation import counts

log = logging.getLogger("grainfall.viewer")

MAX_MESSAGE = 1024
MAX_RATE = 120.0  # messages per second a client may send (a burst of as many is allowed)
MAX_PENDING_STEPS = 10_000  # requested steps not yet run; more requests are not queued
MAX_BRUSH = 32
STATIC = {"/": ("index.html", "text/html"), "/viewer.js": ("viewer.js", "text/javascript"),
          "/viewer.css": ("viewer.css", "text/css")}  # fmt: skip
TOOLS = ("pour", "erase", "solid")
_REQUIRED = object()


class BadMessage(GrainfallError, ValueError):
    """A client message that closes its connection; the text is the logged reason."""


def brush_region(shape: tuple[int, int, int], centre: tuple[int, int, int], radius: int):
    """``(region, mask)``: the grid's ``(z, y, x)`` slices around ``centre`` (x, y, z) and the
    cells of them within ``radius`` of it."""
    x, y, z = centre
    nz, ny, nx = shape
    region = tuple(
        slice(max(0, c - radius), min(n, c + radius + 1)) for c, n in ((z, nz), (y, ny), (x, nx))
    )
    zz, yy, xx = np.ogrid[region]
    mask = (xx - x) ** 2 + (yy - y) ** 2 + (zz - z) ** 2 <= radius * radius
    return region, mask


def paint(block: np.ndarray, mask: np.ndarray, tool: str, material: int) -> int:
    """Apply a brush to ``block`` in place; returns the cells changed. ``pour`` fills void
    cells with ``material``, ``solid`` fills void cells with solid, ``erase`` voids all."""
    ids = block & MATERIAL_MASK
    if tool == "erase":
        hit = mask & (ids != VOID_ID)
        block[hit] = VOID_ID
    else:
        hit = mask & (ids == VOID_ID)
        block[hit] = material if tool == "pour" else SOLID_ID
    return int(np.count_nonzero(hit))


@dataclass(eq=False)
class _Client:
    """One connection: its rate limit, and the one task that writes to it, which sends every
    reply in order but holds only the newest frame and stats, so a slow reader never holds up
    the broadcast (or other clients)."""

    ws: Any
    sent_version: int = -1  # the grid version of the newest frame handed to the sender
    tokens: float = MAX_RATE
    last: float = field(default_factory=time.monotonic)
    frame: bytes | None = None
    text: str | None = None
    replies: list[str] = field(default_factory=list)
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    def reply(self, text: str) -> None:
        """Queue a reply to this client (replies are never dropped)."""
        self.replies.append(text)
        self.ready.set()

    def offer(self, data: bytes | str, version: int | None) -> None:
        """Hand ``data`` to the sender, replacing what it has not sent yet."""
        if isinstance(data, bytes):
            self.frame, self.sent_version = data, version
        else:
            self.text = data
        self.ready.set()

    async def pump(self) -> None:
        """Send what :meth:`offer` leaves, newest only, until the connection ends."""
        try:
            while not self.ws.closed:
                await self.ready.wait()
                self.ready.clear()
                replies, self.replies = self.replies, []
                for reply in replies:
                    await self.ws.send_str(reply)
                text, frame, self.text, self.frame = self.text, self.frame, None, None
                if text is not None:
                    await self.ws.send_str(text)
                if frame is not None:
                    await self.ws.send_bytes(frame)
        except (ConnectionError, RuntimeError) as exc:
            log.info("viewer: dropping a client: %s", exc)

    def allow(self) -> bool:
        now = time.monotonic()
        self.tokens = min(MAX_RATE, self.tokens + (now - self.last) * MAX_RATE)
        self.last = now
        self.tokens -= 1.0
        return self.tokens >= 0.0


class Viewer:
    """Holds what the page shows: a live simulation of a scene, or a saved run."""

    def __init__(
        self, source: Scene | Run, backend: str = "auto", seed: int = 0, fps: float = 30.0
    ) -> None:
        self.scene = source if isinstance(source, Scene) else None
        self.run = source if isinstance(source, Run) else None
        self.backend, self.seed, self.fps = backend, seed, fps
        self.lock = threading.Lock()
        self.version = 0  # bumped whenever the grid changes
        self.frame_index = 0
        self.paused = self.run is not None
        self.steps_per_second_limit: float | None = None
        self._rate = (0.0, 0.0)  # (steps/s, time of the measure)
        self._awake = 1.0  # the share of the grid awake (sparse stepping), at the last snapshot
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._pending_steps = 0
        self._waiting = 0  # commands waiting for the lock; the stepping thread yields to them
        self._count_lock = threading.Lock()
        if self.scene is not None:
            self.sim = self.scene.simulation(backend=backend, seed=seed)
            self.materials = self.scene.materials
            self.shape = self.sim.shape
        else:
            self.sim = None
            self.materials = self.run.materials
            self.shape = self.run.shape
            damaged = [k for k, _ in self.run.check()]
            intact = sorted(set(range(len(self.run))) - set(damaged))
            if not intact:
                raise InputError(f"{self.run.path}: no frame of the run reads back intact")
            if damaged:
                log.warning("viewer: %s: frames %s are missing or damaged; the viewer refuses "
                            "them", self.run.path, ", ".join(map(str, damaged)))  # fmt: skip
            self.frame_index = intact[0]
        self._thread = threading.Thread(
            target=self._step_loop, name="grainfall-stepper", daemon=True
        )

    @contextlib.contextmanager
    def _commanding(self):
        """The lock, for anyone but the stepping thread, which lets such a waiter go first
        (a plain lock would let it take the lock straight back after each stretch)."""
        with self._count_lock:
            self._waiting += 1
        with self.lock:
            with self._count_lock:
                self._waiting -= 1
            yield

    # --- what the page sees -----------------------------------------------------------------

    def info(self) -> dict:
        nz, ny, nx = self.shape
        return {
            "type": "info",
            "mode": "live" if self.sim else "playback",
            "grid": [nx, ny, nz],
            "backend": self.sim.backend_name if self.sim else self.run.attrs.get("backend"),
            "materials": [
                {"id": i, "name": m.name, "kind": m.kind.value, "color": list(m.color)}
                for i, m in enumerate(self.materials)
            ],
            "frames": len(self.run) if self.run else None,
            "steps": self.run.steps if self.run else None,
            "max_brush": MAX_BRUSH,
        }

    def snapshot(self) -> tuple[int, int, np.ndarray]:
        """``(version, step, material ids)`` of the grid now."""
        with self._commanding():
            if self.sim is not None:
                self._awake = self.sim.awake_fraction  # read here, under the lock, for stats
                return self.version, self.sim.t, self.sim.cells & MATERIAL_MASK
            k = self.frame_index
            return self.version, self.run.steps[k], self.run.frame(k) & MATERIAL_MASK

    def stats(self, cells: np.ndarray, step: int) -> dict:
        rate = self._rate[0] if not self.paused else 0.0
        return {
            "type": "stats",
            "step": step,
            "paused": self.paused,
            "steps_per_second": rate,
            "cell_updates_per_second": rate * cells.size,
            "counts": counts(cells, self.materials),
            "frame": self.frame_index if self.run else None,
            "limit": self.steps_per_second_limit,
            "awake": self._awake if self.sim is not None else None,
        }

    # --- stepping ---------------------------------------------------------------------------

    def start(self) -> None:
        if self.sim is not None:
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()
            cores.share().limit(self._most_threads)  # what the process had before

    def _step_loop(self) -> None:
        import numba

        # Leave one core to compressing frames and to the browser: on 2 cores this keeps the
        # page at 30 frames/s and costs the stepping almost nothing (they fight otherwise).
        self._most_threads = cores.share().most
        cores.share().limit(self._most_threads - 1)
        numba.set_num_threads(cores.share().threads())  # for backends that do not ask
        chunk, done, since = 1, 0, time.perf_counter()
        while not self._stop.is_set():
            if self.paused and not self._pending_steps:
                self._rate = (0.0, time.perf_counter())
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
            elapsed = time.perf_counter() - start
            # hold the lock ~10 ms at a time, so painting and frames never wait long
            chunk = max(1, min(4096, int(chunk * 0.010 / max(elapsed, 1e-6))))
            if self._waiting:
                time.sleep(0.001)  # a command waits for the lock: let it have it first
            if not self.paused:
                done += n
                now = time.perf_counter()
                if now - since > 0.5:
                    self._rate = (done / (now - since), now)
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
            self._require_live(kind)
            self._pending_steps = min(MAX_PENDING_STEPS, self._pending_steps + message["n"])
            self._wake.set()
        elif kind == "reset":
            self._require_live(kind)
            with self._commanding():
                old = self.sim
                self.sim = self.scene.simulation(backend=self.backend, seed=self.seed)
                old.close()
                self.version += 1
        elif kind == "speed":
            self.steps_per_second_limit = message["steps_per_second"]
        elif kind == "seek":
            if self.run is None:
                raise BadMessage("seek is for saved runs")
            try:
                self.run.frame(message["frame"])
            except RunError as exc:  # a damaged frame: say so, and keep showing the last one
                log.warning("viewer: %s", exc)
                return {"type": "error", "message": str(exc)}
            with self._commanding():
                self.frame_index = message["frame"]
                self.version += 1
        elif kind == "paint":
            self._require_live(kind)
            centre = (message["x"], message["y"], message["z"])
            with self._commanding():
                region, mask = brush_region(self.shape, centre, message["radius"])
                block = self.sim.get_region(region)
                changed = paint(block, mask, message["tool"], message["material"])
                if changed:
                    self.sim.set_region(region, block)
                    self.version += 1
                step = self.sim.t
            return {"type": "painted", "tool": message["tool"], "changed": changed,
                    "center": list(centre), "radius": message["radius"], "step": step}  # fmt: skip
        return None

    def _require_live(self, kind: str) -> None:
        if self.sim is None:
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
        nz, ny, nx = self.shape
        last_frame = len(self.run) - 1 if self.run else 0
        # field -> (int | float | a tuple of choices, lowest, highest, default or _REQUIRED)
        schema = {
            "pause": {}, "play": {}, "reset": {},
            "step": {"n": (int, 1, 10_000, 1)},
            "speed": {"steps_per_second": (float, MIN_SPEED, 1e7, None)},  # None: no limit
            "seek": {"frame": (int, 0, last_frame, _REQUIRED)},
            "paint": {"x": (int, 0, nx - 1, _REQUIRED), "y": (int, 0, ny - 1, _REQUIRED),
                      "z": (int, 0, nz - 1, _REQUIRED), "radius": (int, 0, MAX_BRUSH, _REQUIRED),
                      "material": (int, 0, len(self.materials) - 1, _REQUIRED),
                      "tool": (TOOLS, None, None, _REQUIRED)},
        }  # fmt: skip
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


#: The slowest speed limit a client may ask for, in steps per second: one step every 10 s.
MIN_SPEED = 0.1


def encode_frame(sequence: int, step: int, frame: int, cells: np.ndarray) -> bytes:
    """A binary frame message (see the module docstring)."""
    nz, ny, nx = cells.shape
    header = b"GF01" + struct.pack("<IQIIII", sequence, step, nx, ny, nz, frame)
    return header + zstd.encode(np.ascontiguousarray(cells, dtype=np.uint8))


async def _no_content(request):
    from aiohttp import web

    return web.Response(status=204)


class ViewerServer:
    """Runs a :class:`Viewer` behind an aiohttp application on ``host:port`` (0: any port)."""

    def __init__(self, viewer: Viewer, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.viewer, self.host, self.port = viewer, host, port
        self.clients: set[_Client] = set()
        self._runner = None

    def app(self):
        from aiohttp import web

        app = web.Application(middlewares=[self._same_origin_only()])
        for route, (name, content_type) in STATIC.items():
            app.router.add_get(route, self._static(name, content_type))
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

    def _static(self, name: str, content_type: str):
        from aiohttp import web

        body = importlib.resources.files(__package__).joinpath("static", name).read_bytes()

        async def handler(request):
            return web.Response(body=body, content_type=content_type,
                                headers={"Cache-Control": "no-store"})  # fmt: skip

        return handler

    async def start(self) -> str:
        """Start serving; returns the page's address."""
        from aiohttp import web

        self.viewer.start()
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

    def start_in_thread(self) -> str:
        """Serve from a background thread (for notebooks and tests); returns the address."""
        import concurrent.futures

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
        client = _Client(ws)
        self.clients.add(client)
        peer = request.remote
        sender = asyncio.get_running_loop().create_task(client.pump())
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
                    reply = self.viewer.handle(command)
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
                version, step, cells = await loop.run_in_executor(None, self.viewer.snapshot)
                if stale:
                    sequence += 1
                    frame = await loop.run_in_executor(
                        None, encode_frame, sequence, step, self.viewer.frame_index, cells
                    )
                    for client in stale:
                        client.offer(frame, version)
                if now - last_stats > 0.25:
                    last_stats = now
                    text = json.dumps(self.viewer.stats(cells, step))
                    for client in list(self.clients):
                        client.offer(text, None)
            except Exception:  # never let one bad round stop the frames of every client
                log.exception("viewer: a broadcast round failed")


def serve(source: Scene | Run, backend: str = "auto", host: str = "127.0.0.1",
          port: int = 8765, seed: int = 0) -> None:  # fmt: skip
    """Serve until Ctrl-C, printing the address."""
    viewer = Viewer(source, backend=backend, seed=seed)
    server = ViewerServer(viewer, host, port)

    async def main():
        address = await server.start()
        print(f"grainfall viewer: {address} (Ctrl-C to stop)", flush=True)
        try:
            await asyncio.Event().wait()
        finally:
            await server.stop()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        print("viewer stopped")
