"""Any message a page may send ends in a valid command or a BadMessage, quickly, and a valid
command applies without any other error."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grainfall import scenes
from grainfall.viewer.viewer import BadMessage, Viewer

KEYS = ["type", "n", "steps_per_second", "frame", "x", "y", "z", "radius", "material", "tool"]
TYPES = ["pause", "play", "reset", "step", "speed", "seek", "paint", "launch"]
values = (
    st.integers(-5, 40) | st.integers() | st.floats() | st.booleans() | st.none()
    | st.sampled_from([*TYPES, "pour", "erase", "solid"]) | st.text(max_size=6)
    | st.lists(st.integers(), max_size=3)
)  # fmt: skip
messages = st.dictionaries(st.sampled_from(KEYS), values, max_size=8).map(
    lambda d: {"type": d.get("type") if d.get("type") in TYPES else "paint", **d}
)


@pytest.fixture(scope="module")
def viewer():
    return Viewer(scenes.builtin("pile", 16), backend="cpu")


@settings(max_examples=1200, deadline=1000, derandomize=True, database=None)
@given(messages | st.text(max_size=40))
def test_any_message_is_a_command_or_a_bad_message(viewer, message):
    text = message if isinstance(message, str) else json.dumps(message, allow_nan=True)
    try:
        command = viewer.validate(text)
    except BadMessage as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert all(not (isinstance(v, float) and not math.isfinite(v)) for v in command.values())
    try:
        viewer.handle(command)
    except BadMessage:
        pass  # refused by the mode (seek in a live scene): still one clear reason


header_text = (
    st.text(max_size=30) | st.integers(-(2**70), 2**70).map(str)
    | st.recursive(st.integers() | st.text(max_size=4), lambda inner: st.lists(inner, max_size=3)
                   | st.dictionaries(st.sampled_from(["sand", "water", "x"]), inner, max_size=3),
                   max_leaves=8).map(json.dumps)
    | st.integers(1, 3000).map(lambda depth: "[" * depth + "]" * depth)
)  # fmt: skip


@settings(max_examples=1200, deadline=1000, derandomize=True, database=None)
@given(st.none() | header_text, st.none() | header_text)
def test_any_save_headers_are_a_step_and_totals_or_one_reason(viewer, step, totals):
    from grainfall.core import MAX_STEP
    from grainfall.viewer.server import _save_headers

    headers = {k: v for k, v in (("X-Grainfall-Step", step), ("X-Grainfall-Totals", totals))
               if v is not None}  # fmt: skip
    try:
        t, found = _save_headers(headers, viewer.materials)
    except ValueError as exc:
        assert str(exc).startswith(("X-Grainfall-Step", "X-Grainfall-Totals"))
        assert "\n" not in str(exc)
        return
    assert 0 <= t <= MAX_STEP and set(found) <= set(viewer.materials.names)
