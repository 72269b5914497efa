import pytest

from grainfall.viewer.server import Viewer, ViewerServer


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
