"""The viewer's server: serves the page, and streams a viewer's frames to pages that stream.

One aiohttp application serves the package's page (``/`` and the files of
:func:`grainfall.viewer.bundle.page_files`: HTML, CSS, ES modules, GLSL, the shaders; nothing
else), ``/manifest.json``, a live scene's bundle (:data:`grainfall.viewer.bundle.SCENE_FILES`:
a page with WebGPU steps the scene itself from them, and the server does nothing more for it)
and a WebSocket at ``/ws`` for pages that stream: a :class:`~grainfall.viewer.viewer.Viewer`
answers their commands (the messages are documented in :mod:`.viewer`, the frames in
:mod:`.wire`). A broadcast task offers each streaming client the newest grid at most ``fps``
times a second, so drawing never waits for stepping. A client may send at most
:data:`MAX_RATE` messages a second.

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
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core import MAX_STEP, check_grid
from ..errors import InputError
from ..io.runs import Run
from ..scenes import Scene
from . import bundle
from .viewer import MAX_MESSAGE, BadMessage, SaveRefused, Viewer
from .wire import encode_update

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


MAX_RATE = 120.0  # messages per second a client may send (a burst of as many is allowed)
CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css",
                 ".json": "application/json", ".wgsl": "text/wgsl", ".vert": "text/plain",
                 ".frag": "text/plain", ".gz": "application/octet-stream"}  # fmt: skip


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


def _grid_from_gzip(body: bytes, shape: tuple[int, int, int], materials):
    """The grid in a gzipped body, and with momentum its aux bytes after it (else None),
    inflated no further than their size."""
    size = int(np.prod(shape))
    expected = 2 * size if materials.has_aux else size
    inflate = zlib.decompressobj(wbits=31)
    try:
        raw = inflate.decompress(body, expected + 1)
    except zlib.error:
        raise ValueError("the body is not gzip") from None
    if len(raw) != expected or inflate.unconsumed_tail or not inflate.eof:
        what = "the grid and its aux bytes'" if materials.has_aux else "the grid's"
        raise ValueError(f"the body holds {len(raw)}+ bytes, not {what} {expected}")
    data = np.frombuffer(raw, np.uint8)
    cells = check_grid(data[:size].reshape(shape).copy(), len(materials), "the saved grid")
    aux = data[size:].reshape(shape).copy() if materials.has_aux else None
    return cells, aux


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
        # a saved grid comes gzipped: at most a little more than the grid (and its aux bytes)
        app = web.Application(
            middlewares=[self._same_origin_only()],
            client_max_size=(2 if self.viewer.materials.has_aux else 1) * nz * ny * nx + 2**20,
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
        C order ``(nz, ny, nx)``, tags included; with momentum its aux bytes after it, alike),
        gzipped; headers ``X-Grainfall-Step`` and
        ``X-Grainfall-Totals`` (JSON: the sources' totals by material name). A bad request
        gets 400 and a one-line reason, a save that cannot be made 409."""
        from aiohttp import web

        try:
            t, totals = _save_headers(request.headers, self.viewer.materials)
            cells, aux = _grid_from_gzip(
                await request.read(), self.viewer.shape, self.viewer.materials
            )
        except ValueError as exc:
            log.warning("viewer: refused a save: %s", exc)
            return web.Response(status=400, text=str(exc))
        loop = asyncio.get_running_loop()
        try:
            save = self.viewer.source.save
            reply = await loop.run_in_executor(None, save, t, cells, totals, aux)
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
