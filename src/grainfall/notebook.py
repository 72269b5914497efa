"""A live 3D view of a simulation or a saved run in a notebook (JupyterLab, Notebook 7, VS Code,
marimo): an anywidget drawing with the page's own modules (the WebGL2 ray caster, the orbiting
camera, the picking of a cell under the pointer).

>>> import grainfall
>>> sim = grainfall.scenes.builtin("pile", 32).simulation()
>>> grainfall.show(sim)          # or sim as the last expression of a cell   # doctest: +SKIP
>>> sim.step(200)                # the view follows                          # doctest: +SKIP

Drag to orbit, scroll to zoom; with the pour, solid or erase tool, a click paints where it
points, in the simulation's own grid (it shows in ``sim.cells``). A run plays on a timeline:
``grainfall.show(open_run("bowl.zarr"))`` (``grainfall.io.runs.open_run``). After each change
only the layers that changed travel to the view, as in the streaming viewer.
"""

from __future__ import annotations

from importlib import resources

import numpy as np
import traitlets

from .core import MATERIAL_MASK
from .errors import InputError
from .io.runs import Run
from .simulation import Simulation
from .viewer.brush import brush_region, paint
from .viewer.bundle import colourings_json, materials_json
from .viewer.viewer import Colouring
from .viewer.wire import changed_runs

try:
    import anywidget
except ImportError:  # pragma: no cover - the notebook extra not installed
    raise ImportError("grainfall.show needs anywidget: pip install 'grainfall[notebook]'") from None

#: The page's modules the view loads (each imports none of the others), and its shaders.
MODULES = ("camera.js", "pick.js", "render.js")
SHADERS = ("raycast.vert", "raycast.frag")
TOOLS = ("orbit", "pour", "solid", "erase")


def _static(name: str) -> str:
    return resources.files("grainfall.viewer").joinpath("static", name).read_text()


class View(anywidget.AnyWidget):
    """The view of one simulation or run. Its state: ``info`` (the grid's ``[nx, ny, nz]``,
    the materials, the mode, the colourings and, for a run, its steps), ``step``, ``frame``
    (the frame of a run shown) and ``colour_by`` (one of ``info["colourings"]``: "material",
    or with heat "temperature", with momentum "speed"). Grids travel as messages: ``{"type":
    "frame", "step", "runs"}`` with the layers ``runs`` (``[lo, hi)`` each, or all of them
    where ``runs`` is null) as one buffer, ``uint8`` in C order ``(z, y, x)``: material ids,
    coloured by temperature or speed with a shade in their high 5 bits."""

    _esm = resources.files("grainfall.viewer").joinpath("static", "widget.js").read_text()
    _css = resources.files("grainfall.viewer").joinpath("static", "widget.css").read_text()
    modules = traitlets.Dict().tag(sync=True)
    info = traitlets.Dict().tag(sync=True)
    step = traitlets.Int(0).tag(sync=True)
    frame = traitlets.Int(0).tag(sync=True)
    colour_by = traitlets.Unicode("material").tag(sync=True)

    def __init__(self, source: Simulation | Run) -> None:
        super().__init__(
            modules={name: _static(name) for name in (*MODULES, *SHADERS)},
            info=_info(source),
        )
        self.source = source
        self._colouring = Colouring(source.materials)
        self._sent: np.ndarray | None = None
        self.on_msg(self._message)
        if isinstance(source, Simulation):
            self.step = source.t
            self._unwatch = source.watch(lambda sim: self._push(*self._grid()))
        else:
            self.step = source.steps[0] if source.steps else 0
            self.observe(lambda change: self._show_frame(change["new"]), names="frame")
        self.observe(self._recolour, names="colour_by")

    @traitlets.validate("colour_by")
    def _known_colouring(self, proposal) -> str:
        choices = list(self.info["colourings"])
        if proposal["value"] not in choices:
            raise traitlets.TraitError(
                f"colour_by must be one of {', '.join(choices)}, got {proposal['value']!r}"
            )
        return proposal["value"]

    def _recolour(self, change) -> None:
        self._colouring.by = change["new"]
        self._push(*self._grid(), whole=True)

    def _grid(self) -> tuple[np.ndarray, int, np.ndarray | None]:
        """``(cells, step, aux)`` shown now (``aux`` None where the colouring needs none)."""
        shaded = self.colour_by != "material"
        if isinstance(self.source, Simulation):
            return self.source.cells, self.source.t, self.source.aux if shaded else None
        k = self.frame
        return self.source.frame(k), self.source.steps[k], self.source.aux(k) if shaded else None

    def _show_frame(self, k: int) -> None:
        if not 0 <= k < len(self.source):
            return
        self._push(*self._grid())

    def _push(
        self, cells: np.ndarray, step: int, aux: np.ndarray | None = None, whole: bool = False
    ) -> None:
        """Send what changed since the last grid sent (every layer at first, or ``whole``)."""
        # the view draws material ids, as the streaming page, maybe shaded by their aux bytes
        cells = self._colouring.shade(cells & MATERIAL_MASK, aux)
        if self._sent is None or whole:
            runs, data = None, cells
        else:
            runs = [[lo, hi] for lo, hi in changed_runs(self._sent, cells)]
            if not runs:
                self.step = step
                return
            data = np.concatenate([cells[lo:hi] for lo, hi in runs])
        self._sent = cells
        self.step = step
        self.send({"type": "frame", "step": int(step), "runs": runs},
                  buffers=[np.ascontiguousarray(data).tobytes()])  # fmt: skip

    def _message(self, _, content: dict, buffers) -> None:
        kind = content.get("type") if isinstance(content, dict) else None
        if kind == "ready":  # a view (re)drew: it needs the whole grid
            self._push(*self._grid(), whole=True)
        elif kind == "paint" and isinstance(self.source, Simulation):
            self._paint(content)

    def _paint(self, content: dict) -> None:
        """A stroke from the view: ``cell`` (x, y, z), ``radius``, ``tool``, ``material``."""
        sim = self.source
        try:
            x, y, z = (int(v) for v in content["cell"])
            radius, tool, material = (
                int(content["radius"]),
                content["tool"],
                int(content["material"]),
            )
        except (KeyError, TypeError, ValueError):
            return  # not a stroke: a view sends none such
        if tool not in TOOLS[1:] or not 0 <= material < len(sim.materials) or not 0 <= radius <= 16:
            return
        region, mask = brush_region(sim.shape, (x, y, z), radius)
        block = sim.get_region(region)
        if paint(block, mask, tool, material):
            sim.set_region(region, block)  # the watcher sends the layers it changed

    def close(self) -> None:
        """Stop following the simulation (a later :func:`show` makes a new view)."""
        source = getattr(self, "source", None)  # ipywidgets closes half-made widgets too
        if isinstance(source, Simulation):
            self._unwatch()
            source._view = None
        super().close()


def _info(source: Simulation | Run) -> dict:
    nz, ny, nx = source.shape
    kept = isinstance(source, Simulation) or source.has_aux  # a run saves its aux bytes
    shown = {
        "grid": [nx, ny, nz],
        "materials": materials_json(source.materials),
        "colourings": colourings_json(source.materials, None if kept else ("material",)),
    }
    if isinstance(source, Simulation):
        return {**shown, "mode": "live"}
    return {**shown, "mode": "playback", "steps": list(source.steps)}


def show(source: Simulation | Run) -> View:
    """The notebook view of ``source``: a :class:`~grainfall.Simulation` (live: it follows
    every step and takes strokes) or a saved :class:`~grainfall.io.runs.Run` (a timeline).
    A simulation has one view, shown again by each call."""
    if isinstance(source, Simulation):
        if source._view is None:
            source._view = View(source)
        return source._view
    if isinstance(source, Run):
        if not source.steps:
            raise InputError(f"{source.path}: the run has no frame to show")
        return View(source)
    raise InputError(f"show takes a Simulation or a Run, got {type(source).__name__}")
