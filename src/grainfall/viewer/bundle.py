"""What the page needs to step a scene itself, or to play a saved run without a server.

A *scene bundle* is everything that determines a run, in files the page reads with ``fetch``:

* ``scene.json``: the grid's size, seed, first step, materials, the sources (each mask packed
  to bits, little-endian bit order, base64), the constants of the data contract that the
  page's stepping repeats (partition offsets, hash salts, the symmetries and base-radix
  weights that ``step.wgsl`` reads), and ``gpu``: the buffer sizes, the ``Grid`` uniform,
  the pass program and its tables with which the page drives ``step.wgsl`` and
  ``passes.wgsl`` as the wgpu backend does (:func:`grainfall.backends.webgpu_passes.page_plan`);
* ``cells.bin.gz``: the grid, ``uint8`` in C order ``(nz, ny, nx)``, tags included, gzip;
* ``table.bin.gz``: the compiled transition table, little-endian ``uint32``, gzip;
* ``quiet.bin.gz``: :attr:`grainfall.rules.Rules.quiet` as bits (little-endian), gzip: which
  block states let a brick sleep.

A *run bundle* is ``run.json`` (size, materials, the step of each frame) and
``frames/K.bin.gz`` (frame ``K``'s material ids, ``uint8``, ``(nz, ny, nx)``, gzip).

The viewer's server serves a scene bundle beside its page (``manifest.json`` says which);
:func:`write_site` writes the page and a bundle to a folder that any static host serves.
"""

from __future__ import annotations

import base64
import gzip
import importlib.resources
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from .. import core, render, rules
from ..backends import shaders
from ..backends.webgpu_bricks import quiet_words
from ..backends.webgpu_passes import page_plan
from ..core import MATERIAL_MASK
from ..errors import InputError
from ..files import make_folder_public, replace_folder
from ..io.runs import Run
from ..materials import MaterialTable
from ..scenes import Scene

#: Bumped when a bundle's files change meaning; the page refuses other versions.
BUNDLE_FORMAT = 3
#: The files of a scene bundle (:func:`scene_files`).
SCENE_FILES = ("scene.json", "cells.bin.gz", "table.bin.gz", "quiet.bin.gz")
#: gzip level of bundle files: level 6 makes a 256^3 grid in well under a second.
_GZIP_LEVEL = 6


def contract() -> dict:
    """The constants of ``docs/design.md``'s data contract that the page repeats."""
    return {
        "offsets": [list(o) for o in core.OFFSETS],
        "golden": core.GOLDEN,
        "level_salt": core.LEVEL_SALT,
        "level_every": core.LEVEL_EVERY,
        "slide_salt": core.SLIDE_SALT,
        "void": core.VOID_ID,
        "solid": core.SOLID_ID,
    }


def materials_json(materials: MaterialTable) -> list[dict]:
    """The materials as the page lists them: id, name, kind and RGBA colour (0-255)."""
    return [
        {"id": i, "name": m.name, "kind": m.kind.value, "color": list(m.color)}
        for i, m in enumerate(materials)
    ]


def colourings_json(materials: MaterialTable, which: tuple[str, ...] | None = None) -> dict:
    """What the page may colour cells by (``which``, or every one of
    :func:`grainfall.render.colourings`): for each, ``palette``, the RGBA (0-255) of a cell by
    its whole byte (256 x 4, :func:`grainfall.render.palette`), and but for "material"
    ``shades``, the shade (0..31) of a cell of material ``m`` with aux byte ``e`` at ``256 m +
    e`` (:func:`grainfall.render.shade_table`), which the page puts in the byte's high 5 bits."""
    out = {}
    for by in render.colourings(materials) if which is None else which:
        rgba = np.round(255 * render.palette(materials, by)).astype(np.uint8)
        out[by] = {"palette": [int(c) for c in rgba.ravel()]}
        if by != "material":
            out[by]["shades"] = [int(c) for c in render.shade_table(materials, by).ravel()]
    return out


def scene_files(scene: Scene, seed: int = 0) -> dict[str, bytes]:
    """The files of ``scene``'s bundle (module docstring), by name."""
    compiled = rules.compile(scene.materials)
    cells = scene.cells()
    nz, ny, nx = cells.shape
    consts = shaders.step_consts(compiled)
    description = {
        "format": BUNDLE_FORMAT,
        "kind": "scene",
        "name": scene.name,
        "grid": [nx, ny, nz],
        "seed": int(seed),
        "t": 0,
        "materials": materials_json(scene.materials),
        "colourings": colourings_json(scene.materials),
        "radix": compiled.radix,
        "consts": [int(c) for c in consts],
        "sources": [_source_json(s) for s in scene.sources()],
        "contract": contract(),
        "gpu": page_plan(compiled, cells.shape),
    }
    return {
        "scene.json": json.dumps(description).encode(),
        "cells.bin.gz": _gzip(cells),
        "table.bin.gz": _gzip(compiled.table.astype("<u4")),
        "quiet.bin.gz": _gzip(quiet_words(compiled).astype("<u4")),
    }


def _source_json(source) -> dict:
    region = [[s.start, s.stop] for s in source.region]
    bits = np.packbits(np.ascontiguousarray(source.mask, dtype=bool).ravel(), bitorder="little")
    return {
        "action": source.action,
        "material": int(source.material),
        "every": int(source.every),
        "energy": source.energy,  # the aux byte of the cells it makes (null: the material's)
        "region": region,
        "mask": base64.b64encode(bits.tobytes()).decode(),
    }


def run_files(
    run: Run, progress: Callable[[int], None] | None = None
) -> Iterator[tuple[str, bytes]]:
    """``(name, bytes)`` of ``run``'s bundle, ``run.json`` last (the frames a reader needs
    before it); ``progress(k)`` after each frame. A damaged frame raises :class:`InputError`."""
    nz, ny, nx = run.shape
    damaged = run.check()
    if damaged:
        k, reason = damaged[0]
        raise InputError(f"{run.path}: frame {k} is {reason}; only a run whose every frame "
                         "reads back intact can be played on the web")  # fmt: skip
    for k in range(len(run)):
        yield f"frames/{k}.bin.gz", _gzip(run.frame(k) & MATERIAL_MASK)
        if progress:
            progress(k)
    description = {
        "format": BUNDLE_FORMAT,
        "kind": "run",
        "name": Path(run.path).name,
        "grid": [nx, ny, nz],
        "materials": materials_json(run.materials),
        "colourings": colourings_json(run.materials, ("material",)),
        "steps": [int(s) for s in run.steps],
        "backend": run.attrs.get("backend"),
    }
    yield "run.json", json.dumps(description).encode()


def _gzip(array: np.ndarray) -> bytes:
    return gzip.compress(np.ascontiguousarray(array).tobytes(), _GZIP_LEVEL, mtime=0)


def contract_js() -> str:
    """``contract.js``, the ES module of the constants the page's scripts share with Python,
    generated here (never typed into JavaScript): the bundle format it reads and the bits of a
    cell that hold its material."""
    return (
        "// Generated by grainfall.viewer.bundle.contract_js from the Python that defines each.\n"
        f"export const BUNDLE_FORMAT = {BUNDLE_FORMAT}; // of scene.json and run.json\n"
        f"export const MATERIAL_MASK = {MATERIAL_MASK}; // a cell's material; the rest are tags\n"
    )


def page_files() -> dict[str, bytes]:
    """The page (HTML, CSS, ES modules, GLSL), the assembled shaders and ``contract.js``, by
    name."""
    static = importlib.resources.files(__package__).joinpath("static")
    files = {entry.name: entry.read_bytes() for entry in static.iterdir() if entry.is_file()}
    files.update({name: shaders.source(name).encode() for name in shaders.SHADERS})
    files["contract.js"] = contract_js().encode()
    return files


def manifest(host: str, bundle: str | None, saves: bool = False) -> bytes:
    """``manifest.json``: who serves the page (``"server"`` or ``"static"``), which bundle
    (``"scene"``, ``"run"`` or None) lies beside it, and whether the server saves frames."""
    return json.dumps(
        {"generator": "grainfall", "format": BUNDLE_FORMAT, "host": host, "bundle": bundle,
         "saves": saves}
    ).encode()  # fmt: skip


def _is_site(folder: Path) -> bool:
    """Whether ``folder`` is a site :func:`write_site` wrote: its ``manifest.json`` is a
    static grainfall manifest (one without ``generator``: from grainfall before it named
    itself, with exactly the keys it wrote then)."""
    try:
        found = json.loads((folder / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(found, dict) or found.get("host") != "static":
        return False
    if "generator" in found:
        return found["generator"] == "grainfall"
    return set(found) == {"format", "host", "bundle", "saves"}


def write_site(
    out: str | Path,
    bundle: Iterator[tuple[str, bytes]] | dict[str, bytes],
    kind: str,
    overwrite: bool = False,
) -> Path:
    """Write the page, ``bundle``'s files (of ``kind`` ``"scene"`` or ``"run"``) and the
    manifest to the folder ``out``, built beside it and renamed into place, so a failure
    leaves any folder there as it was. ``overwrite`` replaces an existing folder only where
    a previous call wrote it (its ``manifest.json`` says so)."""
    out = Path(out)
    if out.exists():
        if not overwrite:
            raise InputError(f"{out} exists; pass --overwrite to replace it")
        if not _is_site(out):
            raise InputError(
                f"{out} exists and is not a site grainfall web wrote (its manifest.json is "
                "missing or not grainfall's): choose another --out"
            )
    out.parent.mkdir(parents=True, exist_ok=True)
    build = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    try:
        items = bundle.items() if isinstance(bundle, dict) else bundle
        for name, data in [*page_files().items(), *items]:
            path = build / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        (build / "manifest.json").write_bytes(manifest("static", kind))
        make_folder_public(build)  # mkdtemp makes it private; a static host must read it
        if out.exists():
            replace_folder(out, build, out.with_name(f".{out.name}.old-{os.getpid()}"))
        else:
            build.rename(out)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
    return out
