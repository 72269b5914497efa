"""The viewer's sources without a browser: commands, their validation and defaults."""

import json

import pytest

from grainfall import scenes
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
