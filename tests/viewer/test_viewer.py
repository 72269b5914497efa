"""The viewer in Debian's headless Chromium, streaming from the server: the page's own
buttons, keys and mouse."""

import asyncio
import json
import re
import time
import urllib.request

import numpy as np
import pytest
from pages import click_canvas_centre, wait_for

from grainfall import Simulation, scenes
from grainfall.core import MATERIAL_MASK
from grainfall.io.runs import RunWriter, open_run
from grainfall.scenes import Box, Scene
from grainfall.viewer.brush import brush_region
from grainfall.viewer.viewer import MAX_MESSAGE

SAND = 4


def small_scene():
    return Scene(
        (24, 24, 16),
        shapes=[
            Box("solid", lo=(0, 0, 0), hi=(24, 24, 2)),
            Box("sand", lo=(2, 2, 2), hi=(8, 8, 8)),
        ],
        name="test",
    )


def open_viewer(page, url):
    page.goto(url + "?mode=stream")
    wait_for(page, "grainfall.connected && grainfall.framesDrawn > 0 && grainfall.stats")


def test_page_connects_and_draws_the_scene_in_its_colours(serve, page, output_dir):
    viewer, url = serve(small_scene())
    open_viewer(page, url)
    page.screenshot(path=output_dir / "viewer.png")
    canvas = page.locator("#view").screenshot(path=output_dir / "canvas.png")
    import imageio.v3 as iio

    pixels = iio.imread(canvas)[..., :3].reshape(-1, 3).astype(float) + 1
    for name in ("sand", "solid"):
        colour = np.array(viewer.materials[name].color[:3], float) + 1
        hue = np.abs(pixels / pixels.sum(1, keepdims=True) - colour / colour.sum()) < 0.04
        assert hue.all(1).sum() > 500, f"no {name} on the canvas"
    text = page.locator("#figures").inner_text()
    assert "24×24×16" in text and "cpu" in text and "sand" in text
    # the block of sand collapses into a heap and comes to rest: its bricks fall asleep
    wait_for(page, "document.getElementById('fig-awake').textContent === '0.0%'")


def test_pause_step_paint_erase_and_reset(serve, page):
    viewer, url = serve(small_scene())
    open_viewer(page, url)
    page.click("#play")  # pause
    wait_for(page, "grainfall.stats.paused === true")
    t = viewer.source.sim.t
    time.sleep(0.5)
    assert viewer.source.sim.t == t, "pause did not stop the step counter"
    page.click("#step")
    deadline = time.time() + 10
    while viewer.source.sim.t != t + 1 and time.time() < deadline:
        time.sleep(0.02)
    assert viewer.source.sim.t == t + 1

    before = viewer.source.sim.cells
    sand_before = viewer.source.sim.counts()["sand"]
    page.click(".swatch[data-material='4']")  # sand, which selects the pour tool
    page.keyboard.press("]")  # brush 3
    click_canvas_centre(page)
    wait_for(page, "grainfall.lastPainted && grainfall.lastPainted.tool === 'pour'")
    painted = page.evaluate("grainfall.lastPainted")
    region, mask = brush_region(before.shape, tuple(painted["center"]), painted["radius"])
    expected = int(np.count_nonzero(mask & ((before[region] & MATERIAL_MASK) == 0)))
    assert painted["radius"] == 3 and painted["changed"] == expected > 0
    assert viewer.source.sim.counts()["sand"] == sand_before + expected

    page.keyboard.press("e")  # erase
    click_canvas_centre(page)
    wait_for(page, "grainfall.lastPainted.tool === 'erase'")
    erased = page.evaluate("grainfall.lastPainted")["changed"]
    assert erased > 0 and viewer.source.sim.counts()["sand"] < sand_before + expected

    page.keyboard.press("r")  # reset
    deadline = time.time() + 10
    while viewer.source.sim.t != 0 and time.time() < deadline:
        time.sleep(0.02)
    assert np.array_equal(viewer.source.sim.cells, small_scene().cells())
    page.keyboard.press(" ")  # play again
    deadline = time.time() + 10
    while viewer.source.sim.t < 5 and time.time() < deadline:
        time.sleep(0.02)
    assert viewer.source.sim.t >= 5


def test_a_saved_run_plays_back_frame_by_frame(serve, page, tmp_path):
    sim = Simulation(scenes.bowl(20))
    with RunWriter.create(
        tmp_path / "r.zarr", sim.shape, {"seed": 0, "every": 10, "steps": 40}
    ) as w:
        w.append(0, sim.cells, {})
        for _ in range(4):
            sim.step(10)
            w.append(sim.t, sim.cells, {})
    run = open_run(tmp_path / "r.zarr")
    _, url = serve(run)
    open_viewer(page, url)
    assert page.locator("#timeline").is_visible() and not page.locator("#tools").is_visible()
    page.click("#play")
    wait_for(page, "grainfall.frameIndex === 4")
    assert page.evaluate("grainfall.frameHistory") == [0, 1, 2, 3, 4]
    total = page.evaluate("grainfall.cells.reduce((a, b) => a + b, 0)")
    assert total == int((run.frame(4) & MATERIAL_MASK).sum())
    assert "step 40" in page.locator("#frame-label").inner_text()


async def _probe(url, payloads):
    """Send each payload on its own connection; return the close code each one got, while a
    watcher connection keeps receiving frames."""
    import aiohttp

    ws_url = url.replace("http", "ws") + "ws"
    codes = []
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(ws_url) as watcher:
            for payload in payloads:
                async with session.ws_connect(ws_url) as ws:
                    await ws.receive(timeout=10)  # info
                    if isinstance(payload, bytes):
                        await ws.send_bytes(payload)
                    elif isinstance(payload, list):
                        for text in payload:
                            if ws.closed:
                                break
                            await ws.send_str(text)
                    else:
                        await ws.send_str(payload)
                    while not ws.closed:
                        msg = await ws.receive(timeout=10)
                        if msg.type.name in ("CLOSE", "CLOSED", "CLOSING"):
                            break
                    codes.append(ws.close_code)
            frames = 0
            while frames < 3:
                msg = await watcher.receive(timeout=10)
                frames += msg.type.name == "BINARY"
    return codes


def run_in_own_loop(coroutine):
    """Run a coroutine on a fresh event loop in another thread (Playwright owns this one's)."""
    import concurrent.futures

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coroutine).result()


def test_malformed_and_oversized_messages_close_only_their_connection(serve):
    viewer, url = serve(small_scene())
    flood = [json.dumps({"type": "speed", "steps_per_second": None})] * 400
    payloads = [
        b"\x00\x01binary",
        "not json",
        json.dumps({"type": "launch"}),
        json.dumps({"type": "paint", "x": 999, "y": 0, "z": 0, "radius": 1, "tool": "pour",
                    "material": 4}),
        json.dumps({"type": "paint", "x": 1, "y": 1, "z": 3, "radius": 1, "tool": "fire",
                    "material": 4}),
        json.dumps({"type": "step", "n": "many"}),
        "x" * (MAX_MESSAGE + 10),
        flood,
    ]  # fmt: skip
    t = viewer.source.sim.t
    codes = run_in_own_loop(asyncio.wait_for(_probe(url, payloads), 60))
    assert codes[:-2] == [1008] * 6 and codes[-2] == 1009 and codes[-1] == 1008
    assert viewer.source.sim.t > t and not viewer.source.paused  # the simulation went on


def test_only_the_package_files_are_served(serve):
    _, url = serve(small_scene())
    for name in ("main.js", "step.wgsl", "raycast.frag", "manifest.json", "scene.json"):
        assert urllib.request.urlopen(url + name).status == 200
    for path in ("../pyproject.toml", "static/index.html", "etc/passwd", "%2e%2e/README.md"):
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(url + path)
        assert info.value.code == 404


def test_the_pages_shared_constants_are_generated_and_typed_in_no_script(serve):
    from importlib.resources import files

    from grainfall.core import MATERIAL_MASK
    from grainfall.viewer.bundle import BUNDLE_FORMAT

    _, url = serve(small_scene())
    served = urllib.request.urlopen(url + "contract.js").read().decode()
    assert f"export const BUNDLE_FORMAT = {BUNDLE_FORMAT};" in served
    assert f"export const MATERIAL_MASK = {MATERIAL_MASK};" in served
    scripts = [f for f in files("grainfall.viewer").joinpath("static").iterdir()
               if f.name.endswith(".js")]  # fmt: skip
    assert "contract.js" not in {f.name for f in scripts}  # generated, never a file
    typed = [f.name for f in scripts
             if re.search(r"\b(BUNDLE_FORMAT|MATERIAL_MASK) =", f.read_text())]  # fmt: skip
    assert not typed, f"a generated constant typed in {typed}"


def test_the_streamed_grid_equals_the_servers_after_many_deltas(serve, page):
    viewer, url = serve(scenes.builtin("layers", 24))  # a random mix sorting itself
    open_viewer(page, url)
    wait_for(page, "grainfall.source.deltasReceived > 10")
    page.evaluate("grainfall.stepTo(300)")
    assert page.evaluate("grainfall.stats.t") == 300 and viewer.source.sim.t == 300
    shown = np.array(page.evaluate("grainfall.readCells().then((c) => Array.from(c))"), np.uint8)
    assert np.array_equal(shown, (viewer.source.sim.cells & MATERIAL_MASK).ravel())
