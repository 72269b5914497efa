"""Any scene file, well formed or not, ends in a Scene or a one-line SceneError, quickly."""

import string

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grainfall.scenes import Scene, SceneError

WORDS = ["grid", "size", "shapes", "emitters", "drains", "materials", "type", "box", "sphere",
         "cylinder", "cone", "bowl", "funnel", "mix", "array", "vox", "material", "sand",
         "water", "void", "solid", "lo", "hi", "center", "radius", "base", "height", "only",
         "thickness", "outlet", "weights", "seed", "path", "origin", "every", "shape", "name",
         "kind", "density", "color", "mobility", "granular", "liquid"]  # fmt: skip
scalars = (
    st.integers(-20, 80)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from(WORDS)
    | st.text(string.printable, max_size=8)
    | st.booleans()
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.sampled_from(WORDS) | st.text(max_size=4), inner, max_size=5)
    ),
    max_leaves=30,
)
documents = st.dictionaries(st.sampled_from(WORDS), values, max_size=5)
FUZZ = settings(
    max_examples=900, deadline=1000, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow],
)  # fmt: skip


def one_line_or_scene(build):
    try:
        scene = build()
    except SceneError as exc:
        assert str(exc) and "\n" not in str(exc)
    else:
        assert isinstance(scene, Scene)


@FUZZ
@given(documents)
def test_any_table_is_a_scene_or_a_scene_error(data):
    one_line_or_scene(lambda: Scene.from_dict(data, name="fuzz.toml"))


@FUZZ
@given(st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_any_file_is_a_scene_or_a_scene_error(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("fuzz") / "fuzz.toml"
    path.write_bytes(b"[grid]\nsize = [8, 8, 8]\n" + content)
    one_line_or_scene(lambda: Scene.load(path))
