import os

import pytest
from pages import ARGS, CHROMIUM

from grainfall.viewer.server import ViewerServer
from grainfall.viewer.viewer import Viewer


@pytest.fixture
def serve():
    """``serve(source)`` starts a viewer of ``source`` on a free port: ``(viewer, url)``."""
    servers = []

    def start(source):
        server = ViewerServer(Viewer(source, backend="cpu"), "127.0.0.1", 0)
        url = server.start_in_thread()
        servers.append(server)
        return server.viewer, url

    yield start
    for server in servers:
        server.stop_thread()


@pytest.fixture(scope="module")
def browser():
    """Debian's headless Chromium (skips where it is not installed)."""
    playwright_api = pytest.importorskip("playwright.sync_api")
    if not os.path.exists(CHROMIUM):
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield browser
        browser.close()


@pytest.fixture
def page(browser):
    """A fresh page; the test fails if a script on it raised."""
    page = browser.new_page(viewport={"width": 900, "height": 600})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    yield page
    page.close()
    assert not errors, errors
