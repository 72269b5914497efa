"""The page steps scenes itself with WebGPU (Debian's headless Chromium on its software
adapter): bit for bit the reference backend, after steps and after painting, from the viewer's
server and from a static site that `grainfall web` wrote; and a saved run played from files."""

import dataclasses
import json
import os
import socket
import subprocess
import sys
import time

import imageio.v3 as iio
import numpy as np
import pytest
from pages import click_canvas_centre, wait_for

from grainfall import Simulation, render, scenes
from grainfall.cli import main
from grainfall.core import MATERIAL_MASK
from grainfall.io.runs import open_run
from grainfall.materials import default
from grainfall.viewer.brush import brush_region, paint
from grainfall.viewer.server import ViewerServer
from grainfall.viewer.viewer import Viewer

NO_WEBGPU = "Object.defineProperty(navigator, 'gpu', { value: undefined })"


def open_page(page, url, mode="webgpu"):
    page.goto(url)
    wait_for(page, "grainfall.error || (grainfall.stats && grainfall.framesDrawn > 0)", 60)
    assert page.evaluate("grainfall.error") is None
    assert page.evaluate("grainfall.mode") == mode
    assert page.locator("#fig-mode").inner_text() == mode


def page_cells(page, t):
    """The page's grid at step ``t`` (it pauses and steps there)."""
    page.evaluate(f"grainfall.stepTo({t})")
    assert page.evaluate("grainfall.stats.t") == t
    data = page.evaluate("grainfall.readCells().then((c) => Array.from(c))")
    return np.array(data, dtype=np.uint8)


def reference(scene, steps, seed=0):
    sim = Simulation(scene.cells(), scene.materials, "reference", seed, sources=scene.sources())
    sim.step(steps)
    return sim


@pytest.mark.parametrize(
    "name, size",
    [("dam-break", 32), ("layers", 16), ("pile", 16), ("silo", 24), ("hourglass", 16),
     ("volcano", 24), ("sandcastle", 32), ("kettle", 24)],
)  # fmt: skip
def test_the_page_steps_every_kind_of_scene_as_the_reference_does(serve, page, name, size):
    # water and gas levelling, three fluids, an emitter, a drain, a funnel of sand, reactions,
    # cohesion, heat
    scene = scenes.builtin(name, size)
    viewer, url = serve(scene)
    open_page(page, url)
    expected = reference(scene, 300)
    assert np.array_equal(page_cells(page, 300), expected.cells.ravel())
    if scene.materials.has_heat:  # the energies too
        aux = page.evaluate("grainfall.readAux().then((a) => Array.from(a))")
        assert np.array_equal(np.array(aux, np.uint8), expected.aux.ravel())
    assert viewer.source.sim.t == 0, "the server stepped although the page does"


def test_painting_on_the_page_and_stepping_on_equal_the_reference(serve, page):
    scene = scenes.builtin("dam-break", 32)
    _, url = serve(scene)
    open_page(page, url)
    page_cells(page, 60)  # paused at step 60
    page.click(".swatch[data-material='4']")  # sand: the pour tool
    page.keyboard.press("]")
    click_canvas_centre(page)
    wait_for(page, "grainfall.lastPainted && grainfall.lastPainted.tool === 'pour'")
    stroke = page.evaluate("grainfall.lastPainted")
    assert stroke["step"] == 60 and stroke["changed"] > 0

    sim = reference(scene, 60)
    region, mask = brush_region(sim.shape, tuple(stroke["center"]), stroke["radius"])
    block = sim.get_region(region)
    assert paint(block, mask, "pour", 4) == stroke["changed"]
    sim.set_region(region, block)
    sim.step(200)
    assert np.array_equal(page_cells(page, 260), sim.cells.ravel())
    # a reset goes back to the scene; stepping from there repeats the run exactly
    assert np.array_equal(page_cells(page, 100), reference(scene, 100).cells.ravel())


def test_pause_and_play_act_on_the_page_at_once(serve, page):
    _, url = serve(scenes.builtin("pile", 16))
    open_page(page, url)
    wait_for(page, "grainfall.stats.t > 20")
    page.keyboard.press(" ")  # pause
    wait_for(page, "grainfall.stats.paused === true")
    t = page.evaluate("grainfall.stats.t")
    time.sleep(0.5)
    assert page.evaluate("grainfall.stats.t") == t
    page.click("#step")
    wait_for(page, f"grainfall.stats.t === {t + 1}")
    page.keyboard.press(" ")
    wait_for(page, f"grainfall.stats.t > {t + 10}")


def test_without_webgpu_the_servers_page_streams(serve, page):
    page.add_init_script(NO_WEBGPU)
    _, url = serve(scenes.builtin("pile", 16))
    open_page(page, url, mode="stream")
    assert "streaming" in page.locator("#status").inner_text()
    wait_for(page, "grainfall.stats.step > 0")


@pytest.fixture
def static_host():
    """``host(folder)`` serves a folder with Python's own static file server: the URL."""
    processes = []

    def host(folder):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        command = [sys.executable, "-m", "http.server", str(port), "-b", "127.0.0.1", "-d"]
        process = subprocess.Popen([*command, str(folder)], stderr=subprocess.DEVNULL)
        processes.append(process)
        deadline = time.time() + 30
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return f"http://127.0.0.1:{port}/"
            except OSError:
                time.sleep(0.1)
        raise RuntimeError("the static file server did not start")

    yield host
    for process in processes:
        process.terminate()
        process.wait(10)


def test_a_static_site_steps_the_scene_without_python(static_host, page, tmp_path, capsys):
    site = tmp_path / "site"
    assert main(["web", "layers", "--size", "16", "--seed", "7", "--out", str(site)]) == 0
    assert "python -m http.server" in capsys.readouterr().out
    open_page(page, static_host(site))
    expected = reference(scenes.builtin("layers", 16), 200, seed=7).cells.ravel()
    assert np.array_equal(page_cells(page, 200), expected)


@pytest.mark.parametrize("name, steps", [("silo", 90), ("pile", 90), ("dam-break", 30)])
def test_a_static_site_steps_a_scene_with_momentum_as_the_reference(
    static_host, page, tmp_path, name, steps
):
    # falls that end in a drain and start at a spout, fluids that level with their falls
    scene = scenes.builtin(name, 24)
    scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    site = tmp_path / "site"
    assert main(["web", name, "--size", "24", "--momentum", "--out", str(site)]) == 0
    open_page(page, static_host(site))
    expected = reference(scene, steps)  # still falling
    assert np.array_equal(page_cells(page, steps), expected.cells.ravel())
    aux = page.evaluate("grainfall.readAux().then((a) => Array.from(a))")
    assert expected.aux.any() and np.array_equal(np.array(aux, np.uint8), expected.aux.ravel())


def test_a_static_site_says_what_is_missing_without_webgpu(static_host, browser, tmp_path):
    site = tmp_path / "site"
    main(["web", "pile", "--size", "16", "--out", str(site)])
    page = browser.new_page()
    page.add_init_script(NO_WEBGPU)
    page.goto(static_host(site))
    wait_for(page, "grainfall.error !== null")
    assert "no WebGPU" in page.locator("#status").inner_text()
    page.close()


def test_a_static_site_plays_back_a_saved_run(static_host, page, tmp_path):
    out = tmp_path / "run.zarr"
    main(["run", "hourglass", "--size", "16", "--steps", "40", "--every", "8", "--out", str(out)])
    site = tmp_path / "site"
    main(["web", str(out), "--out", str(site)])
    run = open_run(out)
    open_page(page, static_host(site), mode="playback")
    assert page.locator("#timeline").is_visible() and not page.locator("#tools").is_visible()
    page.click("#play")
    wait_for(page, f"grainfall.frameIndex === {len(run) - 1}")
    assert page.evaluate("grainfall.frameHistory") == list(range(len(run)))
    shown = np.array(page.evaluate("grainfall.readCells().then((c) => Array.from(c))"), np.uint8)
    assert np.array_equal(shown, (run.frame(len(run) - 1) & MATERIAL_MASK).ravel())
    page.evaluate("grainfall.stepTo(16)")
    assert page.evaluate("grainfall.frameIndex") == 2


def test_writing_a_site_over_another_folder_is_refused(tmp_path, capsys):
    keep = tmp_path / "notes"
    keep.mkdir()
    (keep / "mine.txt").write_text("keep me")
    assert main(["web", "pile", "--size", "16", "--out", str(keep), "--overwrite"]) == 2
    assert "not a site grainfall web wrote" in capsys.readouterr().err
    (keep / "manifest.json").write_text('{"name": "another web app", "start_url": "/"}')
    assert main(["web", "pile", "--size", "16", "--out", str(keep), "--overwrite"]) == 2
    assert "not a site grainfall web wrote" in capsys.readouterr().err
    assert (keep / "mine.txt").read_text() == "keep me"
    site = tmp_path / "site"
    main(["web", "pile", "--size", "16", "--out", str(site)])
    assert main(["web", "pile", "--size", "16", "--out", str(site)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["web", "dam-break", "--size", "16", "--out", str(site), "--overwrite"]) == 0
    assert json.loads((site / "scene.json").read_text())["name"] == "dam-break"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "site"]  # nothing hidden
    mask = os.umask(0)
    os.umask(mask)
    assert site.stat().st_mode & 0o777 == 0o777 & ~mask  # a static host can read it


def test_the_speed_limit_holds_the_pages_stepping(serve, page):
    _, url = serve(scenes.builtin("dam-break", 16))
    open_page(page, url)
    page.select_option("#speed", "20")
    wait_for(page, "grainfall.source.limit === 20")
    time.sleep(0.5)  # the stretch under way when the limit came has ended
    t0 = page.evaluate("grainfall.source.sim.t")
    time.sleep(2.0)
    steps = page.evaluate("grainfall.source.sim.t") - t0
    assert 0 < steps <= 2.0 * 20 + 10, steps  # at most the limit, and a stretch beyond it


SMALL_GPU = """Object.defineProperty(GPUSupportedLimits.prototype, "maxStorageBufferBindingSize",
  { get: () => 1024 })"""


def test_a_grid_too_large_for_the_gpu_is_streamed_and_the_page_says_why(serve, page):
    page.add_init_script(SMALL_GPU)  # a GPU whose storage buffers hold 1 KiB
    _, url = serve(scenes.builtin("pile", 16))
    open_page(page, url, mode="stream")
    status = page.locator("#status").inner_text()
    assert "cannot step the scene here" in status and "binding limit of 1024" in status


@pytest.fixture
def saving_server(tmp_path):
    """A viewer of the pile (an emitter) whose pages save to ``tmp_path / "page.zarr"``."""
    server = ViewerServer(
        Viewer(scenes.builtin("pile", 16), backend="cpu", save_to=tmp_path / "page.zarr"),
        "127.0.0.1",
        0,
    )
    url = server.start_in_thread()
    yield server, url, tmp_path / "page.zarr"
    if server._thread.is_alive():
        server.stop_thread()


def test_the_page_saves_its_grid_to_the_servers_run_and_it_resumes(saving_server, page):
    server, url, path = saving_server
    open_page(page, url)
    page_cells(page, 100)
    page.click("#save")
    wait_for(page, "grainfall.lastSaved && grainfall.lastSaved.step === 100")
    page_cells(page, 150)
    page.keyboard.press("s")
    wait_for(page, "grainfall.lastSaved.step === 150")
    page_cells(page, 120)  # back past the last save: refused, and the run stays as it was
    page.click("#save")
    wait_for(page, "grainfall.lastSaved.type === 'error'")
    assert "not after step 150" in page.locator("#saved").inner_text()
    server.stop_thread()  # commits the run

    run = open_run(path)
    assert run.steps == [100, 150] and run.attrs["seed"] == 0
    scene = scenes.builtin("pile", 16)
    for k, t in enumerate(run.steps):
        sim = reference(scene, t)
        assert np.array_equal(run.frame(k), sim.cells)
        saved = {n: v for n, v in run.source_totals[k].items() if v}
        assert saved == {n: v for n, v in sim.source_totals.items() if v}
    assert main(["run", "--resume", str(path), "--steps", "200"]) == 0  # bit for bit
    assert np.array_equal(open_run(path).frame(-1), reference(scene, 200).cells)


def test_a_streaming_page_saves_the_servers_grid(saving_server, page):
    server, url, path = saving_server
    page.goto(url + "?mode=stream")
    wait_for(page, "grainfall.stats && grainfall.framesDrawn > 0")
    page.evaluate("grainfall.stepTo(80)")
    page.click("#save")
    wait_for(page, "grainfall.lastSaved && grainfall.lastSaved.step === 80")
    server.stop_thread()
    assert np.array_equal(open_run(path).frame(0), reference(scenes.builtin("pile", 16), 80).cells)


@pytest.mark.parametrize("mode", ["webgpu", "stream"])
def test_a_viewer_with_momentum_saves_the_aux_bytes_and_the_run_resumes(tmp_path, page, mode):
    scene = scenes.builtin("pile", 16)
    scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    path = tmp_path / "page.zarr"
    server = ViewerServer(Viewer(scene, backend="cpu", save_to=path), "127.0.0.1", 0)
    url = server.start_in_thread()
    page.goto(url + ("?mode=stream" if mode == "stream" else ""))
    wait_for(page, "grainfall.stats && grainfall.framesDrawn > 0")
    assert page.evaluate("grainfall.mode") == mode
    page.evaluate("grainfall.stepTo(80)")
    page.click("#save")
    wait_for(page, "grainfall.lastSaved && grainfall.lastSaved.step === 80")
    server.stop_thread()
    run, expected = open_run(path), reference(scene, 80)
    assert run.has_aux and expected.aux.any()
    assert np.array_equal(run.frame(0), expected.cells)
    assert np.array_equal(run.aux(0), expected.aux)
    assert main(["run", "--resume", str(path), "--steps", "160"]) == 0  # bit for bit
    resumed, expected = open_run(path), reference(scene, 160)
    assert np.array_equal(resumed.frame(-1), expected.cells)
    assert np.array_equal(resumed.aux(len(resumed) - 1), expected.aux)


def test_bad_saves_are_refused_with_a_reason(saving_server):
    import gzip
    import urllib.request

    _, url, path = saving_server
    size = 16**3

    def post(body, step="5", totals="{}", origin=None):
        headers = {"X-Grainfall-Step": step, "X-Grainfall-Totals": totals}
        if origin:
            headers["Origin"] = origin
        request = urllib.request.Request(url + "save", data=body, headers=headers)
        try:
            return urllib.request.urlopen(request).status, ""
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read().decode()

    good = gzip.compress(scenes.builtin("pile", 16).cells().tobytes())
    assert post(b"plain bytes") == (400, "the body is not gzip")
    assert post(gzip.compress(b"\0" * 10))[0] == 400
    assert post(gzip.compress(b"\0" * (size * 50)))[1].startswith("the body holds 4097+")
    assert post(gzip.compress(b"\7" * size))[1].startswith("the saved grid holds material id 7")
    assert "X-Grainfall-Step" in post(good, step="-1")[1]
    assert post(good, step=str(2**62 + 1)) == (400, "X-Grainfall-Step: expected a step in "
                                               f"0..2**62, got '{2**62 + 1}'")  # fmt: skip
    assert post(good, totals="[" * 4000 + "]" * 4000) == (400, "X-Grainfall-Totals: not JSON")
    assert "X-Grainfall-Totals" in post(good, totals='{"unobtainium": 3}')[1]
    assert post(good, origin="http://evil.example")[0] == 403
    assert not path.exists()
    assert post(good)[0] == 200 and post(good)[0] == 409  # the same step again


def test_a_save_the_disk_refuses_is_a_409_with_the_reason(read_only, caplog):
    import gzip
    import urllib.request

    folder, seal = read_only
    seal()
    server = ViewerServer(
        Viewer(scenes.builtin("pile", 16), backend="cpu", save_to=folder / "page.zarr"),
        "127.0.0.1", 0,
    )  # fmt: skip
    url = server.start_in_thread()
    try:
        body = gzip.compress(scenes.builtin("pile", 16).cells().tobytes())
        request = urllib.request.Request(url + "save", data=body, headers={"X-Grainfall-Step": "5"})
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(request)
        assert info.value.code == 409
        assert info.value.read().decode().startswith(f"the run {folder / 'page.zarr'} cannot be")
    finally:
        server.stop_thread()
    assert "Traceback" not in caplog.text and "cannot be written" in caplog.text


def small_repose_scene():
    """Two columns that collapse, clay at 55 degrees and dry sand at 30, over water, and a
    spout pouring more clay: both passes and an emitter."""
    from grainfall.materials import Kind, Material
    from grainfall.scenes import Box, Flow, Scene, Sphere

    table = default().with_material(Material("dry sand", Kind.GRANULAR, 1550.0, repose=30))
    table = table.with_material(Material("clay", Kind.GRANULAR, 1800.0, repose=55))
    shapes = [
        Box("water", lo=(0, 0, 0), hi=(32, 24, 2)),
        Box("clay", lo=(5, 8, 2), hi=(11, 14, 16)),
        Box("dry sand", lo=(20, 8, 2), hi=(26, 14, 16)),
    ]
    spout = Flow(Sphere("clay", center=(8.0, 11.0, 18.0), radius=1.0), "clay")
    return Scene((32, 24, 20), table, shapes, emitters=[spout], name="repose")


def test_a_scene_with_an_angle_of_repose_steps_on_the_page_as_the_reference(serve, page):
    scene = small_repose_scene()
    _, url = serve(scene)
    open_page(page, url)
    assert np.array_equal(page_cells(page, 240), reference(scene, 240).cells.ravel())


@pytest.mark.parametrize(
    "name, by, mode",
    [("kettle", "temperature", "webgpu"), ("kettle", "temperature", "stream"),
     ("pile", "speed", "webgpu")],
)  # fmt: skip
def test_the_page_colours_cells_by_temperature_or_speed(serve, page, name, by, mode, output_dir):
    if mode == "stream":
        page.add_init_script(NO_WEBGPU)
    scene = scenes.builtin(name, 24)
    if by == "speed":
        scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    viewer, url = serve(scene)
    open_page(page, url, mode=mode)
    options = page.eval_on_selector_all("#colour-by option", "all => all.map((o) => o.value)")
    assert options == ["material", by] and page.locator("#colouring").is_visible()
    page_cells(page, 200)  # paused at step 200
    canvas = page.locator("#view")
    by_material = iio.imread(canvas.screenshot(path=output_dir / f"{name}-{mode}.png"))
    page.select_option("#colour-by", by)
    wait_for(page, "grainfall.cells.some((c) => c > 7) && grainfall.framesDrawn > 0")
    shown = np.array(page.evaluate("Array.from(grainfall.cells)"), np.uint8)
    if mode == "webgpu":
        aux = np.array(page.evaluate("grainfall.readAux().then((a) => Array.from(a))"), np.uint8)
    else:
        aux = viewer.source.sim.aux.ravel()
    materials = shown & MATERIAL_MASK
    assert np.array_equal(materials, reference(scene, 200).cells.ravel() & MATERIAL_MASK)
    shades = render.shade_table(scene.materials, by)
    assert np.array_equal(shown >> 3, shades[materials, aux])
    time.sleep(0.5)  # the frame in its new colours drawn
    coloured = iio.imread(canvas.screenshot(path=output_dir / f"{name}-{mode}-{by}.png"))
    change = np.abs(coloured[..., :3].astype(float) - by_material[..., :3]).mean()
    # every cell of the kettle has a temperature; only the pile's falling grains a speed
    assert change > (8 if by == "temperature" else 0.05), f"the picture changed {change:.2f}"


@pytest.mark.parametrize("mode", ["webgpu", "stream"])
def test_the_address_may_ask_for_a_colouring_from_the_start(serve, page, mode):
    if mode == "stream":
        page.add_init_script(NO_WEBGPU)
    _, url = serve(scenes.builtin("kettle", 24))
    page.goto(url + "?colour=temperature")
    wait_for(page, "grainfall.cells && grainfall.cells.some((c) => c > 7)", 60)
    assert page.evaluate("grainfall.mode") == mode
    assert page.locator("#colour-by").input_value() == "temperature"
