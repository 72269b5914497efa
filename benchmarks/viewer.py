"""Frames per second that reach the viewer page while the server steps at full speed.

    python benchmarks/viewer.py [--sizes 128 256] [--seconds 6]

Runs the viewer on the bowl scene, opens it in Debian's headless Chromium (WebGL2 on
SwiftShader, a CPU renderer: the page adapts its drawing resolution) and reads the page's
own count of received frames. Target on 2 cores: >= 20 frames/s at 128^3.
"""

from __future__ import annotations

import argparse
import time

from playwright.sync_api import sync_playwright

from grainfall import scenes
from grainfall.viewer.server import Viewer, ViewerServer

ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
        "--disable-background-networking", "--disable-component-update",
        "--no-first-run"]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    parser.add_argument("--seconds", type=float, default=6.0)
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
                server.viewer.sim.t,
                time.perf_counter(),
            )
            time.sleep(args.seconds)
            frames1, steps1 = page.evaluate("grainfall.framesReceived"), server.viewer.sim.t
            elapsed = time.perf_counter() - start
            draw = page.locator("#fig-draw").inner_text()
            print(
                f"bowl {n}^3: {(frames1 - frames0) / elapsed:.1f} frames/s received, "
                f"{(steps1 - steps0) / elapsed:.0f} steps/s stepped, draw {draw}"
            )
            page.close()
            server.stop_thread()
        browser.close()


if __name__ == "__main__":
    main()
