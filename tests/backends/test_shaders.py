"""The shaders take every constant, uniform struct and binding number they share with Python
from Python."""

import re
from importlib.resources import files

import pytest

from grainfall.backends import shaders


@pytest.mark.parametrize("name", shaders.SHADERS)
def test_every_shared_constant_is_generated_and_typed_nowhere_else(name):
    source = shaders.source(name)
    for constant, value in shaders.constants().items():
        if isinstance(value, tuple):
            assert f"{constant}: array<i32, {len(value)}> = array<i32, {len(value)}>(" in source
        else:
            assert f"const {constant}: u32 = {value}u;" in source
    raw = "".join(
        files("grainfall.backends").joinpath(f).read_text() for f in ("common.wgsl", name)
    )
    typed = set(re.findall(r"^(?:const|var<private>) (\w+)", raw, flags=re.M))
    assert not typed & set(shaders.constants()), "a generated constant typed in WGSL"
    for struct, fields in shaders.structs().items():
        declared = re.search(rf"^struct {struct} \{{\n(.*?)^\}}", source, flags=re.M | re.S)
        assert re.findall(r"(\w+): u32,", declared.group(1)) == list(fields)
        assert f"struct {struct} " not in raw, "a generated struct typed in WGSL"
    for number, binding in enumerate(shaders.BINDINGS[name]):
        assert f"const BINDING_{binding.upper()}: u32 = {number}u;" in source
        assert re.search(rf"@binding\(BINDING_{binding.upper()}\) var(<[^>]*>)? {binding}:", raw)
    assert not re.search(r"@binding\(\d", raw), "a binding numbered in WGSL"


def test_an_unknown_shader_is_refused():
    with pytest.raises(ValueError, match="no shader"):
        shaders.source("nothing.wgsl")
