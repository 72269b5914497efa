"""The notebook view in a real JupyterLab and a real Notebook 7, driven by Debian's headless
Chromium: it draws, follows a step run from Python, and a stroke painted in it shows in
Python; and the example notebook runs top to bottom in a kernel (nbclient)."""

import json
import os
import re
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import nbformat
import numpy as np
import pytest
import traitlets
from nbformat.v4 import new_code_cell, new_notebook
from pages import wait_for
from playwright.sync_api import TimeoutError as PlaywrightTimeout

import grainfall
from grainfall import Simulation, render, scenes
from grainfall.notebook import View

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "notebook.ipynb"
TOKEN = "grainfall-test"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The front ends the view is tested in: the server's module, and where it opens a notebook.
FRONT_ENDS = {"jupyterlab": "lab/tree/{}", "notebook": "notebooks/{}"}


@pytest.fixture(params=sorted(FRONT_ENDS))
def jupyter(request, tmp_path):
    """A JupyterLab or Notebook 7 server on a free port over ``tmp_path``: ``(its base URL,
    the address of a notebook there, given its name)``."""
    port = free_port()
    settings = tmp_path / ".settings"
    news = settings / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    news.parent.mkdir(parents=True)
    news.write_text('{"fetchNews": "false"}')  # no news popup over the notebook
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(tmp_path / ".config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / ".runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings))  # fmt: skip
    log = (tmp_path / "server.log").open("w")  # a file: a pipe nobody reads would fill and stall it
    server = subprocess.Popen(
        [sys.executable, "-m", request.param, "--no-browser", "--ServerApp.ip=127.0.0.1",
         f"--ServerApp.port={port}", f"--ServerApp.token={TOKEN}", "--ServerApp.allow_root=True",
         f"--ServerApp.root_dir={tmp_path}"],
        env=env, stdout=log, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 120
    while True:
        try:
            urllib.request.urlopen(f"{url}api/status?token={TOKEN}", timeout=2)
            break
        except OSError:
            alive = server.poll() is None and time.monotonic() < deadline
            assert alive, (tmp_path / "server.log").read_text()[-4000:]
            time.sleep(0.3)
    yield url, lambda name: f"{url}{FRONT_ENDS[request.param].format(name)}?token={TOKEN}"
    server.terminate()
    server.wait(timeout=30)
    log.close()


@pytest.fixture
def page(browser):
    """A fresh page; the test fails if a script on it raised, but for an error thrown inside
    the front end's own bundle (Notebook 7.7 throws one while it loads its settings, with or
    without the view), which a user meets without grainfall too."""
    page = browser.new_page(viewport={"width": 900, "height": 600})
    errors = []
    page.on("pageerror", errors.append)
    yield page
    page.close()
    front_end = re.compile(r"^\s*at .*/static/(notebook|lab)/[\w.]+\.js")
    frames = [(e.stack or "").splitlines()[1:2] for e in errors]
    ours = [str(e) for e, top in zip(errors, frames, strict=True)
            if not (top and front_end.match(top[0]))]  # fmt: skip
    assert not ours, ours


def kernel_idle(url: str) -> bool:
    """Whether the server has a kernel for a notebook, and it waits for work."""
    with urllib.request.urlopen(f"{url}api/sessions?token={TOKEN}", timeout=5) as answer:
        sessions = json.load(answer)
    return bool(sessions) and all(s["kernel"]["execution_state"] == "idle" for s in sessions)


def write_notebook(path, sources):
    notebook = new_notebook(cells=[new_code_cell(s) for s in sources])
    notebook.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                       "language": "python"}  # fmt: skip
    nbformat.write(notebook, path)


def run_cell(page, index, output_dir):
    """Run cell ``index`` as a user does (click, Shift+Enter) and wait until it has run; a
    key press that the editor missed (it was not focused yet) is pressed again."""
    cell = page.locator(".jp-Notebook .jp-Cell").nth(index)
    prompt = cell.locator(".jp-InputPrompt")
    for _ in range(5):
        cell.locator(".jp-InputArea-editor").click()
        page.keyboard.press("Shift+Enter")
        try:  # the prompt reads [*]: while it runs, [n]: once it has run
            prompt.filter(has_text=re.compile(r"\[(\*|\d+)\]")).wait_for(timeout=10_000)
            break
        except PlaywrightTimeout:
            continue
    try:
        prompt.filter(has_text=re.compile(r"\[\d+\]")).wait_for(timeout=300_000)
    except PlaywrightTimeout:
        page.screenshot(path=output_dir / f"cell-{index}.png")  # what the lab showed
        raise
    return cell


def colour_pixels(png: bytes, rgb) -> int:
    """How many pixels of a screenshot have the hue of ``rgb``."""
    import imageio.v3 as iio

    pixels = iio.imread(png)[..., :3].reshape(-1, 3).astype(float) + 1
    colour = np.array(rgb[:3], float) + 1
    hue = np.abs(pixels / pixels.sum(1, keepdims=True) - colour / colour.sum()) < 0.04
    return int(hue.all(1).sum())


def changed_pixels(before: bytes, after: bytes) -> int:
    """How many pixels differ by more than 30 in a channel between two screenshots."""
    import imageio.v3 as iio

    a, b = (iio.imread(png)[..., :3].astype(int) for png in (before, after))
    return int((np.abs(a - b) > 30).any(-1).sum())


def test_the_view_draws_follows_a_step_and_paints_into_python(jupyter, tmp_path, page,
                                                              output_dir):  # fmt: skip
    write_notebook(tmp_path / "view.ipynb", [
        "import grainfall\nfrom grainfall import Simulation, scenes\n"
        "pile = scenes.builtin('pile', 32)\n"
        "sim = Simulation(pile.cells(), pile.materials.with_momentum(), backend='cpu',\n"
        "                 sources=pile.sources())\nsim",
        "sim.step(80)\nprint('at', sim.t)",
        "print('sand', sim.counts()['sand'])",
        "print('colour', grainfall.show(sim).colour_by)",
    ])  # fmt: skip
    url, address = jupyter
    page.goto(address("view.ipynb"))
    page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=120_000)
    deadline = time.monotonic() + 120
    while not kernel_idle(url):
        assert time.monotonic() < deadline, "the notebook's kernel did not start"
        time.sleep(0.3)
    run_cell(page, 0, output_dir)
    wait_for(page, "document.querySelector('.grainfall-view')?.dataset.drawn > 0", timeout=120)
    view = page.locator(".grainfall-view")
    assert view.get_attribute("data-step") == "0"
    run_cell(page, 1, output_dir)
    wait_for(page, "document.querySelector('.grainfall-view').dataset.step === '80'")
    wait_for(page, "document.querySelector('.grainfall-view').dataset.drawn > 1")
    sand = scenes.builtin("pile", 32).materials["sand"].color
    assert colour_pixels(view.locator("canvas").screenshot(), sand) > 300, "no sand in the view"
    page.screenshot(path=output_dir / f"{output_dir.name.split('[')[-1].rstrip(']')}.png")
    frames = int(view.get_attribute("data-frames"))
    view.locator(".grainfall-tool").select_option("pour")
    view.locator(".grainfall-material").select_option(label="sand")
    box = view.locator("canvas").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.6)
    wait_for(page, f"document.querySelector('.grainfall-view').dataset.frames > {frames}")
    printed = run_cell(page, 2, output_dir).locator(".jp-OutputArea-output", has_text="sand")
    printed.wait_for(timeout=30_000)  # the output may show a moment after the prompt's number
    out = printed.inner_text()
    pile = scenes.builtin("pile", 32)
    unpainted = Simulation(pile.cells(), pile.materials.with_momentum(), backend="cpu",
                           sources=pile.sources())  # fmt: skip
    unpainted.step(80)
    assert int(out.split()[1]) > unpainted.counts()["sand"]  # the stroke poured sand
    frames, drawn = int(view.get_attribute("data-frames")), int(view.get_attribute("data-drawn"))
    by_material = view.locator("canvas").screenshot()
    view.locator(".grainfall-colour").select_option("speed")  # the menu reaches Python
    printed = run_cell(page, 3, output_dir).locator(".jp-OutputArea-output", has_text="colour")
    printed.wait_for(timeout=30_000)
    assert printed.inner_text().split() == ["colour", "speed"]
    wait_for(page, f"document.querySelector('.grainfall-view').dataset.frames > {frames}")
    wait_for(page, f"document.querySelector('.grainfall-view').dataset.drawn > {drawn}")
    recoloured = changed_pixels(by_material, view.locator("canvas").screenshot())
    assert recoloured > 100, f"{recoloured} pixels changed colour"  # the falling sand's


def test_a_view_sends_the_whole_grid_then_only_the_layers_that_changed():
    sim = scenes.builtin("pile", 16).simulation(backend="cpu")
    view = grainfall.show(sim)
    assert grainfall.show(sim) is view  # one view a simulation
    sent = []
    view.send = lambda content, buffers: sent.append((content, buffers[0]))
    view._message(view, {"type": "ready"}, [])
    sim.step(6)
    (whole, data0), (delta, data1) = sent
    assert whole["runs"] is None and np.array_equal(
        np.frombuffer(data0, np.uint8), scenes.builtin("pile", 16).cells().ravel()
    )
    layers = sum(hi - lo for lo, hi in delta["runs"])
    assert delta["step"] == 6 and len(data1) == layers * 16 * 16 < 16**3
    view._message(view, {"type": "paint", "cell": [8, 8, 20], "radius": 99, "tool": "pour",
                         "material": 4}, [])  # fmt: skip
    assert len(sent) == 2  # a stroke out of range does nothing
    view.close()
    assert grainfall.show(sim) is not view


def test_a_run_plays_on_a_timeline(tmp_path):
    from grainfall.cli import main
    from grainfall.io.runs import open_run

    assert main(["run", "pile", "--size", "16", "--steps", "20", "--every", "10",
                 "--out", str(tmp_path / "p.zarr")]) == 0  # fmt: skip
    run = open_run(tmp_path / "p.zarr")
    view = grainfall.show(run)
    assert isinstance(view, View) and view.info["steps"] == [0, 10, 20]
    sent = []
    view.send = lambda content, buffers: sent.append((content, buffers[0]))
    view._message(view, {"type": "ready"}, [])
    view.frame = 2
    assert view.step == 20 and sent[-1][0]["step"] == 20
    frame = np.frombuffer(sent[0][1], np.uint8).reshape(run.shape).copy()
    layers, at = np.frombuffer(sent[-1][1], np.uint8).reshape(-1, 16, 16), 0
    for lo, hi in sent[-1][0]["runs"]:
        frame[lo:hi], at = layers[at : at + hi - lo], at + hi - lo
    assert np.array_equal(frame, run.frame(2))


def test_the_example_notebook_runs_and_is_kept_without_outputs(tmp_path):
    from nbclient import NotebookClient

    notebook = nbformat.read(EXAMPLE, as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None
               for c in notebook.cells if c.cell_type == "code")  # fmt: skip
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()  # fmt: skip
    shown = [o for c in notebook.cells for o in c.get("outputs", [])
             if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]  # fmt: skip
    assert len(shown) >= 2, json.dumps([c.get("outputs") for c in notebook.cells])[:2000]


def test_a_view_colours_by_temperature_and_refuses_what_the_table_cannot_show():
    scene = scenes.builtin("kettle", 16)
    sim = scene.simulation(backend="cpu")
    sim.step(40)
    view = View(sim)
    assert list(view.info["colourings"]) == ["material", "temperature"]
    sent = []
    view.send = lambda content, buffers: sent.append((content, buffers[0]))
    view.colour_by = "temperature"  # the whole grid again, shaded
    shown = np.frombuffer(sent[-1][1], np.uint8).reshape(sim.shape)
    table = render.shade_table(scene.materials, "temperature")
    assert sent[-1][0]["runs"] is None and np.array_equal(shown & 7, sim.cells & 7)
    assert np.array_equal(shown >> 3, table[sim.cells & 7, sim.aux]) and shown.max() > 7
    with pytest.raises(traitlets.TraitError, match=r"colour_by must be one of material, "
                       r"temperature, got 'speed'"):  # fmt: skip
        view.colour_by = "speed"
    view.close()
