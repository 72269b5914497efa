"""Runs on disk: a zarr v3 store, one zstd-compressed chunk per saved frame.

Layout of ``RUN.zarr`` (readable with plain zarr)::

    RUN.zarr/                  group; attributes["grainfall"]: format, package version,
                               material table, scene, seed, backend, every, steps (target)
    RUN.zarr/frames            uint8 array (frame, z, y, x), chunks (1, nz, ny, nx);
                               attributes: "steps" (the step of each frame) and
                               "source_totals" (cells each material gained from emitters
                               minus those drains took, up to that frame)

Frames are appended while the run goes: the chunk is written, then the array's metadata with
the new shape and the frame's step, which commits the frame (an atomic write; frames that
come faster than every :data:`COMMIT_SECONDS` are committed together). A run killed at any
moment keeps every frame committed before, and the array holds complete frames only.
Writing happens on a background thread, so that stepping goes on meanwhile.

>>> import zarr
>>> frames = zarr.open_group("bowl.zarr", mode="r")["frames"]     # doctest: +SKIP
>>> last, step = frames[-1], frames.attrs["steps"][-1]            # doctest: +SKIP
"""

from __future__ import annotations

import json
import queue
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..files import write_atomic
from ..materials import MaterialTable, default
from . import zstd

FORMAT = 1
_SENTINEL = object()
#: Longest time a written frame waits to be committed (made part of the array).
COMMIT_SECONDS = 0.1


class RunError(ValueError):
    """A run folder is missing, not a grainfall run, or inconsistent; the message says which."""


def _zarr():
    import zarr

    return zarr


@dataclass
class Run:
    """A run read from disk.

    Attributes:
        path: the store folder.
        attrs: the ``grainfall`` attributes of the group (see the module docstring).
        steps: the step of each complete frame.
        source_totals: per complete frame, material name -> net cells from emitters/drains.
    """

    path: Path
    attrs: dict[str, Any]
    steps: list[int]
    source_totals: list[dict[str, int]]
    _frames: Any

    @property
    def materials(self) -> MaterialTable:
        return MaterialTable.from_dict(self.attrs["materials"])

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape ``(nz, ny, nx)``."""
        return tuple(self.attrs["grid"])

    def __len__(self) -> int:
        return len(self.steps)

    def frame(self, k: int) -> np.ndarray:
        """Frame ``k`` (negative counts from the end): ``uint8``, ``(nz, ny, nx)``."""
        n = len(self.steps)
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not -n <= k < n:
            raise RunError(f"{self.path}: frame {k} is out of range (the run has {n} frames)")
        return np.asarray(self._frames[int(k) % n])


def open_run(path: str | Path) -> Run:
    """Open a run for reading; errors name the folder and what is wrong with it."""
    path = Path(path)
    zarr = _zarr()
    if not path.exists():
        raise RunError(f"{path}: no such run")
    try:
        group = zarr.open_group(str(path), mode="r")
        attrs = dict(group.attrs["grainfall"])
        frames = group["frames"]
    except Exception as exc:  # zarr raises many kinds for a folder that is not a store
        raise RunError(f"{path}: not a grainfall run ({type(exc).__name__}: {exc})") from None
    steps = list(frames.attrs.get("steps", []))
    totals = list(frames.attrs.get("source_totals", [{}] * len(steps)))
    if attrs.get("format") != FORMAT:
        raise RunError(f"{path}: run format {attrs.get('format')!r}, expected {FORMAT}")
    if frames.shape[0] != len(steps):
        raise RunError(f"{path}: {len(steps)} frame steps recorded but {frames.shape[0]} frames")
    return Run(path, attrs, steps, totals, frames)


def update_attrs(path: str | Path, **changes: Any) -> None:
    """Change fields of a run's ``grainfall`` attributes (one atomic metadata write)."""
    group = _zarr().open_group(str(path), mode="r+")
    group.attrs["grainfall"] = {**group.attrs["grainfall"], **changes}


class RunWriter:
    """Appends frames to a run, on a background thread. Use as a context manager.

    The store is created by zarr; frames are then appended by writing what zarr would write,
    as the zarr v3 format defines it: the chunk (the frame's bytes as a zstd frame, from
    :mod:`grainfall.io.zstd` on the calling thread's cores) at ``frames/K.0.0.0``, then
    ``frames/zarr.json`` with the new shape and the frame's step. Going through zarr's own
    writer costs several milliseconds a frame, longer than the steps between two frames of a
    small grid. The metadata write is atomic (temporary file, then rename) and is the commit:
    a plain zarr reader always sees complete frames.
    """

    def __init__(self, path: Path, steps: list[int], totals: list[dict]) -> None:
        self.path = path
        self._meta_path = path / "frames" / "zarr.json"
        self._meta = json.loads(self._meta_path.read_text())
        codecs = [c.get("name") for c in self._meta.get("codecs", [])]
        encoding = self._meta.get("chunk_key_encoding", {})
        if (
            codecs != ["bytes", "zstd"]
            or encoding.get("name") != "v2"
            or encoding.get("configuration", {}).get("separator") != "."
            or self._meta["shape"][0] != len(steps)
        ):
            raise RunError(f"{path}: frames are not stored the way grainfall writes them")
        self._encoder = zstd.Encoder()
        self._steps = list(steps)
        self._totals = list(totals)
        self._queue: queue.Queue = queue.Queue(maxsize=2)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="grainfall-run-writer", daemon=True)
        self._thread.start()

    @classmethod
    def create(
        cls,
        path: str | Path,
        shape: tuple[int, int, int],
        attrs: dict[str, Any],
        *,
        materials: MaterialTable | None = None,
        overwrite: bool = False,
    ) -> RunWriter:
        """Start a new run at ``path`` with grid ``shape``, the ``grainfall`` attributes and
        the material table of its cells (the default table if None)."""
        path = Path(path)
        zarr = _zarr()
        if path.exists():
            if not overwrite:
                raise RunError(f"{path}: already exists (choose another --out, or --overwrite)")
            open_run(path)  # only ever delete something that is a grainfall run
            shutil.rmtree(path)
        group = zarr.open_group(str(path), mode="w-")
        table = default() if materials is None else materials
        group.attrs["grainfall"] = {
            **attrs,
            "format": FORMAT,
            "grid": list(shape),
            "materials": table.to_dict(),
        }
        group.create_array(
            "frames",
            shape=(0, *shape),
            chunks=(1, *shape),
            dtype="uint8",
            compressors=zarr.codecs.ZstdCodec(level=1),
            fill_value=0,
            dimension_names=("frame", "z", "y", "x"),
            attributes={"steps": [], "source_totals": []},
            # chunk K is the file frames/K.0.0.0: one file a frame, no folder to create
            chunk_key_encoding={"name": "v2", "separator": "."},
        )
        return cls(path, [], [])

    @classmethod
    def resume(cls, path: str | Path) -> tuple[RunWriter, Run]:
        """Reopen a run to append to it."""
        run = open_run(path)
        if not run.steps:
            raise RunError(f"{run.path}: has no complete frame to resume from")
        return cls(run.path, run.steps, run.source_totals), run

    def append(self, t: int, cells: np.ndarray, source_totals: dict[str, int]) -> None:
        """Compress frame ``cells`` of step ``t`` and queue it for writing."""
        self._raise_if_failed()
        totals = {k: v for k, v in source_totals.items() if v}
        self._queue.put((int(t), self._encoder.encode(cells), totals))

    def _work(self) -> None:
        """Write chunks as they come; commit them at most every ``COMMIT_SECONDS``."""
        pending, last_commit = False, time.monotonic()
        while True:
            wait = max(0.0, last_commit + COMMIT_SECONDS - time.monotonic()) if pending else None
            try:
                item = self._queue.get(timeout=wait)
            except queue.Empty:
                item = None  # time to commit what was written
            try:
                if item is not None and item is not _SENTINEL and self._error is None:
                    self._write_chunk(*item)
                    pending = True
                due = time.monotonic() - last_commit >= COMMIT_SECONDS
                if pending and (item is None or item is _SENTINEL or due) and self._error is None:
                    self._commit()
                    pending, last_commit = False, time.monotonic()
            except BaseException as exc:  # reported to the stepping thread
                self._error = exc
            if item is _SENTINEL:
                return

    def _write_chunk(self, t: int, chunk: bytes, totals: dict[str, int]) -> None:
        # Written in place: until a commit counts it, chunk k is not part of the array, so a
        # half-written one is never read (and is overwritten on resume).
        (self.path / "frames" / f"{len(self._steps)}.0.0.0").write_bytes(chunk)
        self._steps.append(t)
        self._totals.append(totals)

    def _commit(self) -> None:
        """Make the chunks written so far part of the array: one atomic metadata write."""
        self._meta["shape"][0] = len(self._steps)
        self._meta["attributes"].update(steps=self._steps, source_totals=self._totals)
        write_atomic(self._meta_path, json.dumps(self._meta))

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise RunError(f"{self.path}: writing a frame failed: {self._error}") from self._error

    @property
    def steps(self) -> list[int]:
        """Steps of the frames written so far (call after :meth:`close` for all of them)."""
        return list(self._steps)

    def close(self) -> None:
        """Write every queued frame and stop the writer."""
        if self._thread.is_alive():
            self._queue.put(_SENTINEL)
            self._thread.join()
        self._raise_if_failed()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
