"""The viewer trusts only its own page, and no client can hold up the others: foreign origins
and hosts, a client that never reads, a flood of step requests, a damaged frame in playback."""

import asyncio
import json
import time
import urllib.request

import aiohttp
import pytest

from grainfall import scenes
from grainfall.cli import main
from grainfall.io.runs import open_run
from grainfall.viewer.viewer import MAX_PENDING_STEPS


def ws_url(url: str) -> str:
    return url.replace("http", "ws") + "ws"


async def handshake(url, headers):
    async with aiohttp.ClientSession() as session:
        try:
            async with session.ws_connect(ws_url(url), headers=headers) as ws:
                return (await ws.receive(timeout=10)).json()["type"]
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status


@pytest.mark.parametrize(
    "origin, expected",
    [("http://evil.example", 403), ("null", 403), (None, "info"), ("OWN", "info")],
)
def test_only_the_viewers_own_page_may_open_a_websocket(serve, origin, expected):
    _, url = serve(scenes.builtin("pile", 16))
    host = url.split("/")[2]
    headers = {} if origin is None else {"Origin": f"http://{host}" if origin == "OWN" else origin}
    assert asyncio.run(handshake(url, headers)) == expected


def test_a_foreign_host_header_is_refused(serve):
    _, url = serve(scenes.builtin("pile", 16))
    request = urllib.request.Request(url, headers={"Host": "evil.example"})
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(request)
    assert info.value.code == 403
    assert urllib.request.urlopen(url).status == 200


def test_malformed_requests_get_400_and_one_line_in_the_log(serve, caplog):
    import socket

    _, url = serve(scenes.builtin("pile", 16))
    port = int(url.rsplit(":", 1)[1].strip("/"))
    for request in (b"GET / HTTP/1.1\r\n\r\n", b"GET / HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n",
                    b"GET /" + b"a" * 10_000 + b" HTTP/1.1\r\nHost: x\r\n\r\n"):  # fmt: skip
        with socket.create_connection(("127.0.0.1", port), timeout=10) as client:
            client.sendall(request)
            assert client.recv(64).startswith(b"HTTP/1.0 400 Bad Request")
    lines = [r for r in caplog.records if "malformed request" in r.getMessage()]
    assert len(lines) == 3 and not any(r.exc_info for r in caplog.records)
    assert "Traceback" not in caplog.text


async def frames_while_another_client_never_reads(url, seconds):
    async with aiohttp.ClientSession() as session:
        stuck = await session.ws_connect(ws_url(url))  # never reads a byte after this
        async with session.ws_connect(ws_url(url)) as reader:
            frames, end = 0, time.monotonic() + seconds
            while time.monotonic() < end:
                msg = await reader.receive(timeout=10)
                frames += msg.type == aiohttp.WSMsgType.BINARY
        await stuck.close()
        return frames


def test_a_client_that_never_reads_delays_no_one(serve):
    # a random mix compresses poorly: the stuck client's buffers fill within a second
    _, url = serve(scenes.builtin("layers", 48))
    assert asyncio.run(frames_while_another_client_never_reads(url, 4.0)) >= 20


async def paint_during_a_step_flood(url, viewer):
    """The steps run between the start of a flood of step requests and a paint after it."""
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(ws_url(url)) as flood, \
                session.ws_connect(ws_url(url)) as painter:  # fmt: skip
            await flood.send_str(json.dumps({"type": "pause"}))
            await asyncio.sleep(0.2)
            start = viewer.source.sim.t
            for _ in range(100):  # a million steps asked for, within the rate limit
                await flood.send_str(json.dumps({"type": "step", "n": 10_000}))
            await asyncio.sleep(0.2)
            paint = {"type": "paint", "x": 8, "y": 8, "z": 20, "radius": 2, "tool": "pour",
                     "material": 4}  # fmt: skip
            await painter.send_str(json.dumps(paint))
            while True:
                msg = await painter.receive(timeout=60)
                if msg.type == aiohttp.WSMsgType.TEXT and msg.json()["type"] == "painted":
                    return msg.json()["step"] - start


def test_a_flood_of_step_requests_does_not_hold_up_a_paint(serve):
    viewer, url = serve(scenes.builtin("pile", 64))
    # the paint went in while requested steps still waited: it did not queue behind them
    # (10,000 steps of this grid take seconds here; the paint came 0.2 s after the flood)
    assert asyncio.run(paint_during_a_step_flood(url, viewer)) < MAX_PENDING_STEPS


async def seek(url, frames):
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(ws_url(url)) as ws:
            await ws.receive(timeout=10)
            replies = []
            for k in frames:
                await ws.send_str(json.dumps({"type": "seek", "frame": k}))
                while True:
                    msg = await ws.receive(timeout=10)
                    if msg.type == aiohttp.WSMsgType.TEXT and msg.json()["type"] == "error":
                        replies.append("error")
                        break
                    if msg.type == aiohttp.WSMsgType.BINARY:
                        replies.append("frame")
                        break
            return replies


def test_a_damaged_frame_in_playback_is_refused_and_playback_goes_on(serve, tmp_path):
    out = tmp_path / "run.zarr"
    main(["run", "hourglass", "--size", "16", "--steps", "40", "--every", "8", "--out", str(out)])
    chunk = out / "frames" / "2.0.0.0"
    chunk.write_bytes(chunk.read_bytes()[:-5])
    _, url = serve(open_run(out))
    assert asyncio.run(seek(url, [2, 3])) == ["error", "frame"]
    assert asyncio.run(seek(url, [4])) == ["frame"]  # a new client is served too
