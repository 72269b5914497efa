"""The viewer page at full speed, in both of its modes, and how long a paint takes.

    python benchmarks/viewer.py [--sizes 64 128 256] [--modes stream webgpu] [--seconds 6]

Runs the viewer's server on the bowl scene and opens its page in Debian's headless Chromium
(WebGL2 and WebGPU on SwiftShader, a CPU renderer: the page adapts its drawing resolution).

* ``stream``: the server steps (backend ``auto``) and streams; the page's own count of
  received frames gives frames/s. Then a second client sends ``--paints`` paints, one every
  0.25 s, and times each until the server's "painted" reply (the paint is in the grid then).
* ``webgpu``: the page steps the scene itself on the browser's WebGPU adapter; its step
  counter gives steps/s, and ``--paints`` paints made through the page's source are timed
  until they are in the page's grid.

Targets on 2 cores: streaming >= 15 frames/s at 256^3, a paint within 100 ms at every size.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import json
import statistics
import time

import aiohttp
from playwright.sync_api import sync_playwright

from grainfall import scenes
from grainfall.viewer.server import ViewerServer
from grainfall.viewer.viewer import Viewer

ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
        "--enable-unsafe-webgpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]  # fmt: skip


def stroke(shape: tuple[int, int, int]) -> dict:
    nz, ny, nx = shape
    return {"x": nx // 2, "y": ny // 2, "z": nz - 3, "radius": 2, "tool": "pour", "material": 4}


async def stream_paint_latencies(url: str, shape: tuple[int, int, int], paints: int) -> list[float]:
    """Seconds from sending each of ``paints`` paints to its "painted" reply."""
    out = []
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url.replace("http", "ws", 1) + "ws", max_msg_size=0) as ws:
            for _ in range(paints):
                start = time.perf_counter()
                await ws.send_str(json.dumps({"type": "paint", **stroke(shape)}))
                while True:
                    msg = await ws.receive(timeout=30)
                    if msg.type == aiohttp.WSMsgType.TEXT and msg.json()["type"] == "painted":
                        break
                out.append(time.perf_counter() - start)
                await asyncio.sleep(0.25)
    return out


def measure_stream(browser, n: int, seconds: float, paints: int) -> str:
    server = ViewerServer(Viewer(scenes.builtin("bowl", n), backend="auto"), port=0)
    url = server.start_in_thread()
    page = browser.new_page(viewport={"width": 960, "height": 600})
    try:
        page.goto(url + "?mode=stream")
        page.wait_for_function("grainfall.framesDrawn > 0", timeout=60_000)
        time.sleep(1.0)
        frames0, start = page.evaluate("grainfall.framesReceived"), time.perf_counter()
        steps0 = server.viewer.source.sim.t
        time.sleep(seconds)
        frames1, steps1 = page.evaluate("grainfall.framesReceived"), server.viewer.source.sim.t
        elapsed = time.perf_counter() - start
        draw = page.locator("#fig-draw").inner_text()
        # in a thread of its own: playwright's sync API holds this thread's event loop
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            work = stream_paint_latencies(url, server.viewer.shape, paints)
            latency = pool.submit(asyncio.run, work).result()
    finally:
        page.close()
        server.stop_thread()
    return (
        f"stream  bowl {n}^3: {(frames1 - frames0) / elapsed:.1f} frames/s received, "
        f"{(steps1 - steps0) / elapsed:.0f} steps/s stepped by the server, draw {draw}; "
        f"{_latency(latency)}"
    )


PAINT_ON_PAGE = """async (stroke) => {
  const start = performance.now();
  await grainfall.source.paint(stroke);
  return (performance.now() - start) / 1000;
}"""


def measure_webgpu(browser, n: int, seconds: float, paints: int) -> str:
    scene = scenes.builtin("bowl", n)
    server = ViewerServer(Viewer(scene, backend="auto"), port=0)
    url = server.start_in_thread()
    page = browser.new_page(viewport={"width": 960, "height": 600})
    try:
        page.goto(url)
        page.wait_for_function("grainfall.error || grainfall.framesDrawn > 0", timeout=120_000)
        if page.evaluate("grainfall.mode") != "webgpu":
            return f"webgpu  bowl {n}^3: not run ({page.evaluate('grainfall.error')})"
        time.sleep(1.0)
        steps0, start = page.evaluate("grainfall.source.sim.t"), time.perf_counter()
        time.sleep(seconds)
        steps1, elapsed = page.evaluate("grainfall.source.sim.t"), time.perf_counter() - start
        frames = page.evaluate("grainfall.framesPerSecond")
        backend = page.locator("#fig-backend").inner_text()
        latency = []
        for _ in range(paints):
            latency.append(page.evaluate(PAINT_ON_PAGE, stroke(scene.grid_shape)))
            time.sleep(0.25)
    finally:
        page.close()
        server.stop_thread()
    return (
        f"webgpu  bowl {n}^3: {(steps1 - steps0) / elapsed:.0f} steps/s on the page "
        f"({backend}), {frames} frames/s drawn from it; {_latency(latency)}"
    )


def _latency(seconds: list[float]) -> str:
    return (
        f"paint applied after {1e3 * statistics.median(seconds):.0f} ms (median), "
        f"{1e3 * max(seconds):.0f} ms (max)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument("--modes", nargs="+", choices=["stream", "webgpu"],
                        default=["stream", "webgpu"])  # fmt: skip
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--paints", type=int, default=12)
    args = parser.parse_args()
    measure = {"stream": measure_stream, "webgpu": measure_webgpu}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        for mode in args.modes:
            for n in args.sizes:
                print(measure[mode](browser, n, args.seconds, args.paints), flush=True)
        browser.close()


if __name__ == "__main__":
    main()
