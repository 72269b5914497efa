"""The viewer's sources without a browser: commands, their validation and defaults."""

import json

import pytest

from grainfall import render, scenes
from grainfall.io.runs import open_run
from grainfall.recording import record
from grainfall.viewer.viewer import BadMessage, Viewer


@pytest.fixture
def viewer():
    return Viewer(scenes.builtin("pile", 16), backend="reference")


@pytest.mark.parametrize(
    "message, reason",
    [
        ({"type": "paint", "x": 1, "y": 1, "z": 1, "radius": 1, "tool": "pour"}, "material"),
        ({"type": "paint", "x": 16, "y": 1, "z": 1, "radius": 1, "tool": "pour", "material": 4},
         r"paint.x: expected a number in \[0, 15\]"),
        ({"type": "step", "n": True}, "step.n"),
        ({"type": "speed", "steps_per_second": "fast"}, "steps_per_second"),
        ({"type": "speed", "steps_per_second": 1e-300}, r"steps_per_second: .* in \[0.1,"),
        ({"type": "speed", "steps_per_second": 1e-6}, "steps_per_second"),
        ({"type": "pause", "now": 1}, "unknown field"),
        ({"type": "explode"}, "unknown message type 'explode'"),
        ([1, 2], "not a JSON object"),
    ],
)  # fmt: skip
def test_bad_commands_are_refused_with_a_reason(viewer, message, reason):
    with pytest.raises(BadMessage, match=reason):
        viewer.validate(json.dumps(message))


def test_defaults_fill_optional_fields(viewer):
    assert viewer.validate('{"type": "step"}') == {"type": "step", "n": 1}
    assert viewer.validate('{"type": "speed"}')["steps_per_second"] is None
    with pytest.raises(BadMessage, match="binary"):
        viewer.validate(b"\x00")


def test_reset_and_step_commands(viewer):
    viewer.handle({"type": "pause"})
    viewer.handle({"type": "step", "n": 3})
    assert viewer.source._pending_steps == 3
    before = viewer.source.sim
    viewer.handle({"type": "reset"})
    assert viewer.source.sim is not before and viewer.source.sim.t == 0
    with pytest.raises(BadMessage, match="seek is for saved runs"):
        viewer.handle({"type": "seek", "frame": 0})


def test_frames_of_a_live_kettle_and_of_its_saved_run_carry_shades_of_temperature(tmp_path):
    scene = scenes.builtin("kettle", 16)
    live = Viewer(scene, backend="reference")
    assert list(live.info()["colourings"]) == ["material", "temperature"]
    with pytest.raises(BadMessage, match=r"colour.by"):
        live.validate('{"type": "colour", "by": "speed"}')  # the kettle has no momentum
    live.source.sim.step(40)
    _, _, _, plain = live.snapshot()
    live.handle(live.validate('{"type": "colour", "by": "temperature"}'))
    _, _, _, shaded = live.snapshot()
    assert live.source.stats()["colour_by"] == "temperature", "every page follows the colouring"
    sim = live.source.sim
    table = render.shade_table(scene.materials, "temperature")
    assert plain.max() <= 7 and (shaded & 7 == plain).all()
    assert (shaded >> 3 == table[plain, sim.aux]).all() and shaded.max() > 7

    path = tmp_path / "kettle.zarr"
    record(scene, path, steps=40, every=20, backend="cpu", progress=False)
    playback = Viewer(open_run(path))
    playback.handle(playback.validate('{"type": "seek", "frame": 2}'))
    playback.handle(playback.validate('{"type": "colour", "by": "temperature"}'))
    _, _, _, frame = playback.snapshot()
    run = open_run(path)
    assert (frame >> 3 == table[run.frame(2) & 7, run.aux(2)]).all() and frame.max() > 7
