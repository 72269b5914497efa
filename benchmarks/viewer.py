"""Frames per second that reach the viewer page while the server steps at full speed, and
how long a paint takes to be applied meanwhile.

    python benchmarks/viewer.py [--sizes 64 128 256] [--seconds 6] [--paints 12]

Runs the viewer on the bowl scene, opens it in Debian's headless Chromium (WebGL2 on
SwiftShader, a CPU renderer: the page adapts its drawing resolution) and reads the page's
own count of received frames. Then a second client sends ``--paints`` paints, one every
0.25 s, and times each until the server's "painted" reply (the paint is in the grid then).
Targets on 2 cores: >= 20 frames/s at 128^3; a paint within 100 ms at every size.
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
from grainfall.viewer.server import Viewer, ViewerServer

ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
        "--disable-background-networking", "--disable-component-update",
        "--no-first-run"]  # fmt: skip


async def paint_latencies(url: str, shape: tuple[int, int, int], paints: int) -> list[float]:
    """Seconds from sending each of ``paints`` paints to its "painted" reply."""
    nz, ny, nx = shape
    paint = {"type": "paint", "x": nx // 2, "y": ny // 2, "z": nz - 3, "radius": 2,
             "tool": "pour", "material": 4}  # fmt: skip
    out = []
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url.replace("http", "ws", 1) + "ws") as ws:
            for _ in range(paints):
                start = time.perf_counter()
                await ws.send_str(json.dumps(paint))
                while True:
                    msg = await ws.receive(timeout=30)
                    if msg.type == aiohttp.WSMsgType.TEXT and msg.json()["type"] == "painted":
                        break
                out.append(time.perf_counter() - start)
                await asyncio.sleep(0.25)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--paints", type=int, default=12)
    args = parser.parse_args()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        for n in args.sizes:
            server = ViewerServer(Viewer(scenes.builtin("bowl", n), backend="auto"), port=0)
            url = server.start_in_thread()
            page = browser.new_page(viewport={"width": 960, "height": 600})
            page.goto(url)
            page.wait_for_function("grainfall.framesDrawn > 0", timeout=60_000)
            time.sleep(1.0)
            frames0, steps0, start = (
                page.evaluate("grainfall.framesReceived"),
                server.viewer.source.sim.t,
                time.perf_counter(),
            )
            time.sleep(args.seconds)
            frames1, steps1 = page.evaluate("grainfall.framesReceived"), server.viewer.source.sim.t
            elapsed = time.perf_counter() - start
            draw = page.locator("#fig-draw").inner_text()
            # in a thread of its own: playwright's sync API holds this thread's event loop
            with concurrent.futures.ThreadPoolExecutor(1) as pool:
                work = paint_latencies(url, server.viewer.shape, args.paints)
                latency = pool.submit(asyncio.run, work).result()
            print(
                f"bowl {n}^3: {(frames1 - frames0) / elapsed:.1f} frames/s received, "
                f"{(steps1 - steps0) / elapsed:.0f} steps/s stepped, draw {draw}; paint "
                f"applied after {1e3 * statistics.median(latency):.0f} ms (median), "
                f"{1e3 * max(latency):.0f} ms (max)"
            )
            page.close()
            server.stop_thread()
        browser.close()


if __name__ == "__main__":
    main()
