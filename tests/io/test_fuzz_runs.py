"""Any run metadata, well formed or not, opens as a run or gives a one-line RunError naming
the run; what opens reads back its frames."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grainfall import Simulation, scenes
from grainfall.io.runs import RunError, RunWriter, open_run

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=4),
    max_leaves=12,
)  # fmt: skip
RUN_FIELDS = ["seed", "every", "steps", "grid", "materials", "scene", "scene_dir", "backend",
              "format", "scene_name"]  # fmt: skip
FRAME_FIELDS = ["steps", "source_totals", "checksums"]


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A run of 3 frames to copy the files of: ``(group attrs, frames' zarr.json, chunks)``."""
    path = tmp_path_factory.mktemp("template") / "t.zarr"
    sim = Simulation(scenes.bowl(8), seed=1)
    with RunWriter.create(path, sim.shape, {"seed": 1, "every": 2, "steps": 4},
                          first=(0, sim.cells, {})) as writer:  # fmt: skip
        for _ in range(2):
            sim.step(2)
            writer.append(sim.t, sim.cells, {})
    files = {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()}
    return path, files


def write(folder, files, group_change, frame_change):
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    for meta_path, key, change in (
        (folder / "zarr.json", "grainfall", group_change),
        (folder / "frames" / "zarr.json", None, frame_change),
    ):
        meta = json.loads(meta_path.read_text())
        attrs = meta["attributes"][key] if key else meta["attributes"]
        for field, value in change.items():
            if value is ...:
                attrs.pop(field, None)
            else:
                attrs[field] = value
        meta_path.write_text(json.dumps(meta))


@settings(max_examples=400, deadline=2000, derandomize=True, database=None)
@given(
    st.dictionaries(st.sampled_from(RUN_FIELDS), json_values | st.just(...), max_size=3),
    st.dictionaries(st.sampled_from(FRAME_FIELDS), json_values | st.just(...), max_size=2),
)
def test_any_metadata_opens_as_a_run_or_is_one_line_naming_it(
    tmp_path_factory, template, group_change, frame_change
):
    _, files = template
    folder = tmp_path_factory.mktemp("fuzz") / "f.zarr"
    write(folder, files, group_change, frame_change)
    try:
        run = open_run(folder)
    except RunError as exc:
        assert str(exc).startswith(str(folder)) and "\n" not in str(exc)
        return
    for k in range(len(run)):  # a run that opens reads back, or names a damaged frame
        try:
            assert run.frame(k).shape == run.shape
        except RunError as exc:
            assert "\n" not in str(exc)
    assert isinstance(run.attrs["seed"], int) and run.materials.names
    assert np.all(np.diff(run.steps) >= 0)
