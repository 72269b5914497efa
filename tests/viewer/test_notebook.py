"""The notebook view in a real JupyterLab, driven by Debian's headless Chromium: it draws,
follows a step run from Python, and a stroke painted in it shows in Python; and the example
notebook runs top to bottom in a kernel (nbclient)."""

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
from nbformat.v4 import new_code_cell, new_notebook
from pages import wait_for
from playwright.sync_api import TimeoutError as PlaywrightTimeout

import grainfall
from grainfall import scenes
from grainfall.notebook import View

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "notebook.ipynb"
TOKEN = "grainfall-test"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def lab(tmp_path):
    """A JupyterLab server on a free port over ``tmp_path``: its base URL."""
    port = free_port()
    settings = tmp_path / ".settings"
    news = settings / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    news.parent.mkdir(parents=True)
    news.write_text('{"fetchNews": "false"}')  # no news popup over the notebook
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(tmp_path / ".config"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / ".runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings))  # fmt: skip
    server = subprocess.Popen(
        [sys.executable, "-m", "jupyterlab", "--no-browser", "--ServerApp.ip=127.0.0.1",
         f"--ServerApp.port={port}", f"--ServerApp.token={TOKEN}", "--ServerApp.allow_root=True",
         f"--ServerApp.root_dir={tmp_path}",
         "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 120
    while True:
        try:
            urllib.request.urlopen(f"{url}api/status?token={TOKEN}", timeout=2)
            break
        except OSError:
            assert server.poll() is None and time.monotonic() < deadline, server.stderr.read()
            time.sleep(0.3)
    yield url
    server.terminate()
    server.wait(timeout=30)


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


def test_the_view_draws_follows_a_step_and_paints_into_python(lab, tmp_path, page, output_dir):
    write_notebook(tmp_path / "view.ipynb", [
        "import grainfall\nfrom grainfall import scenes\n"
        "sim = scenes.builtin('pile', 32).simulation(backend='cpu')\nsim",
        "sim.step(80)\nprint('at', sim.t)",
        "print('sand', sim.counts()['sand'])",
    ])  # fmt: skip
    page.goto(f"{lab}lab/tree/view.ipynb?token={TOKEN}")
    page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=120_000)
    wait_for(page, "document.querySelector('.jp-Notebook-ExecutionIndicator')?.dataset.status "
             "=== 'idle'", timeout=120)  # fmt: skip
    run_cell(page, 0, output_dir)
    wait_for(page, "document.querySelector('.grainfall-view')?.dataset.drawn > 0", timeout=120)
    view = page.locator(".grainfall-view")
    assert view.get_attribute("data-step") == "0"
    run_cell(page, 1, output_dir)
    wait_for(page, "document.querySelector('.grainfall-view').dataset.step === '80'")
    wait_for(page, "document.querySelector('.grainfall-view').dataset.drawn > 1")
    sand = scenes.builtin("pile", 32).materials["sand"].color
    assert colour_pixels(view.locator("canvas").screenshot(), sand) > 300, "no sand in the view"
    page.screenshot(path=output_dir / "notebook.png")
    frames = int(view.get_attribute("data-frames"))
    view.locator(".grainfall-tool").select_option("pour")
    view.locator(".grainfall-material").select_option(label="sand")
    box = view.locator("canvas").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.6)
    wait_for(page, f"document.querySelector('.grainfall-view').dataset.frames > {frames}")
    out = run_cell(page, 2, output_dir).locator(".jp-OutputArea-output").inner_text()
    unpainted = scenes.builtin("pile", 32).simulation(backend="cpu")
    unpainted.step(80)
    assert int(out.split()[1]) > unpainted.counts()["sand"]  # the stroke poured sand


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
