"""Runs on disk: a zarr v3 store, one zstd-compressed chunk per saved frame.

Layout of ``RUN.zarr`` (readable with plain zarr)::

    RUN.zarr/                  group; attributes["grainfall"]: format, package version,
                               material table, scene, seed, backend, every, steps (target)
    RUN.zarr/frames            uint8 array (frame, z, y, x), chunks (1, c, ny, nx): the
                               whole grid (c = nz) for a run of one process, slabs of
                               c = 8 layers for a distributed run (each process writes its
                               own); attributes: "steps" (the step of each frame),
                               "source_totals" (cells each material gained from emitters
                               minus those drains took, up to that frame) and "checksums"
                               (per frame, the CRC-32 of its chunk file frames/K.0.0.0, or
                               the list of those of its chunk files frames/K.J.0.0);
                               with aux bytes, "aux_checksums" (the same for aux/)
    RUN.zarr/aux               only for a table with aux bytes (momentum): uint8 array
                               (frame, z, y, x) chunked as frames, each cell's aux byte;
                               it holds at least the frames committed (frames/zarr.json
                               is the commit: frame K's aux is written before it)

Frames are appended while the run goes: the chunk is written, then the array's metadata with
the new shape and the frame's step, which commits the frame (an atomic write; frames that
come faster than every :data:`COMMIT_SECONDS` are committed together). A run killed at any
moment keeps every frame committed before, and the array holds complete frames only.
Writing happens on a background thread, so that stepping goes on meanwhile.

A run verifies itself: :meth:`Run.frame` reads the chunk file and checks its checksum, so a
missing or damaged frame is an error naming its number (plain zarr would read a missing chunk
as an empty grid), and :meth:`Run.check` lists every such frame.

>>> import zarr
>>> frames = zarr.open_group("bowl.zarr", mode="r")["frames"]     # doctest: +SKIP
>>> last, step = frames[-1], frames.attrs["steps"][-1]            # doctest: +SKIP
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import shutil
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ..core import MAX_STEP
from ..errors import GrainfallError, InputError
from ..files import interrupted_copies, replace_folder, write_atomic
from ..materials import MaterialTable, default
from . import zstd

try:
    import fcntl
except ImportError:  # Windows: runs are not locked there
    fcntl = None

FORMAT = 1
_SENTINEL = object()
_COMMIT = object()
#: Longest time a written frame waits to be committed (made part of the array).
COMMIT_SECONDS = 0.1


class RunError(GrainfallError, ValueError):
    """A run folder is missing, not a grainfall run, or inconsistent; the message says which."""


class RunLock:
    """The one writer's hold on a run folder: an exclusive ``flock`` on the folder itself,
    which the system drops when the process ends, however it ends (a killed writer leaves no
    stale lock). Readers take none."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None
        if fcntl is None:
            return
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        except OSError as exc:
            raise RunError(f"{path}: cannot open the run: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise RunError(
                f"{path}: another process is writing this run (a run has one writer at a "
                "time): wait for it to end"
            ) from None
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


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
        checksums: per complete frame, the CRC-32 of its chunk file, or a list of them
            where a frame is stored in several (None in runs written before grainfall kept
            them).
    """

    path: Path
    attrs: dict[str, Any]
    steps: list[int]
    source_totals: list[dict[str, int]]
    checksums: list[int | list[int]] | None
    #: Layers per chunk file of a frame (``nz``: one file a frame).
    chunk_layers: int = 0
    #: Per complete frame, the checksums of its aux chunk files, like :attr:`checksums`
    #: (None for a run without aux bytes).
    aux_checksums: list[int | list[int]] | None = None

    @property
    def has_aux(self) -> bool:
        """Whether the run keeps each frame's aux bytes (a table with momentum)."""
        return self.aux_checksums is not None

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
        """Frame ``k`` (negative counts from the end): ``uint8``, ``(nz, ny, nx)``; a missing
        or damaged frame raises :class:`RunError` naming it."""
        return self.layers(k, 0, self.shape[0])

    def aux(self, k: int) -> np.ndarray:
        """The aux bytes of frame ``k``: ``uint8``, ``(nz, ny, nx)`` (see :meth:`frame`)."""
        if not self.has_aux:
            raise RunError(
                f"{self.path}: the run keeps no aux bytes (its table has no momentum and no heat)"
            )
        return self.layers(k, 0, self.shape[0], "aux")

    def layers(self, k: int, lo: int, hi: int, array: str = "frames") -> np.ndarray:
        """Layers ``lo .. hi - 1`` of frame ``k``: ``uint8``, ``(hi - lo, ny, nx)``; only the
        chunk files that hold them are read (a process of a distributed run reads its own).
        ``array``: ``"frames"``, or ``"aux"`` for the aux bytes."""
        n = len(self.steps)
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not -n <= k < n:
            raise RunError(f"{self.path}: frame {k} is out of range (the run has {n} frames)")
        k = int(k) % n
        nz, ny, nx = self.shape
        depth = self.chunk_layers or nz
        count = -(-nz // depth)
        checksums = self.aux_checksums if array == "aux" else self.checksums
        expected = None if checksums is None else checksums[k]
        if isinstance(expected, int):
            expected = [expected]
        parts = []
        for j in range(lo // depth, -(-hi // depth)):
            name = f"{k}.0.0.0" if count == 1 else f"{k}.{j}.0.0"
            layers = min(nz, (j + 1) * depth) - j * depth
            chunk = self._chunk(k, self.path / array / name, expected and expected[j],
                                (layers * ny * nx, depth * ny * nx))  # fmt: skip
            parts.append(chunk[: layers * ny * nx])
        cells = np.concatenate(parts).reshape(-1, ny, nx)
        start = lo // depth * depth
        return cells[lo - start : hi - start].copy()

    def _chunk(self, k: int, chunk: Path, checksum: int | None, sizes: tuple[int, int]
               ) -> np.ndarray:  # fmt: skip
        """The bytes of one chunk file of frame ``k``, of one of ``sizes``: an edge chunk is
        stored whole, as zarr pads it (runs written before grainfall padded it hold it
        short)."""
        try:
            data = chunk.read_bytes()
        except FileNotFoundError:
            raise RunError(f"{self.path}: frame {k} is missing (no file {chunk})") from None
        except OSError as exc:
            raise RunError(f"{self.path}: frame {k} cannot be read: {exc.strerror}") from None
        if checksum is not None and zlib.crc32(data) != checksum:
            raise RunError(f"{self.path}: frame {k} is damaged (its checksum does not match)")
        try:
            raw = _decoder().decode(data)
        except Exception:  # numcodecs raises plain RuntimeErrors for corrupt input
            raise RunError(f"{self.path}: frame {k} is damaged (it does not decompress)") from None
        if len(raw) not in sizes:
            raise RunError(f"{self.path}: frame {k} is damaged (it holds {len(raw)} bytes)")
        return np.frombuffer(raw, dtype=np.uint8)

    def check(self) -> list[tuple[int, str]]:
        """``(frame, what is wrong)`` for every missing or damaged frame."""
        problems = []
        for k in range(len(self)):
            try:
                self.frame(k)
                if self.has_aux:
                    self.aux(k)
            except RunError as exc:
                problems.append((k, str(exc).split(f"frame {k} is ", 1)[-1]))
        return problems

    def last_good(self) -> int | None:
        """The last frame that reads back intact (None if none does)."""
        for k in range(len(self) - 1, -1, -1):
            try:
                self.frame(k)
                if self.has_aux:
                    self.aux(k)
            except RunError:
                continue
            return k
        return None


def _decoder():
    from numcodecs import Zstd

    return Zstd()


def open_run(path: str | Path) -> Run:
    """Open a run for reading; errors name the folder and what is wrong with it."""
    path = Path(path)
    zarr = _zarr()
    if not path.exists():
        left = interrupted_copies(path)
        if left:  # an --overwrite killed between its two renames (where they are two)
            raise RunError(
                f"{path}: no such run, but an interrupted --overwrite left its copies in "
                f"{', '.join(map(str, left))} (.old: the run before, .new: the new one): "
                f"rename the one to keep to {path}"
            )
        raise RunError(f"{path}: no such run")
    try:
        group = zarr.open_group(str(path), mode="r")
        attrs = dict(group.attrs["grainfall"])
        frames = group["frames"]
        frame_attrs = dict(frames.attrs)
    except Exception as exc:  # zarr raises many kinds for a folder that is not a store
        raise RunError(f"{path}: not a grainfall run ({type(exc).__name__}: {exc})") from None
    if attrs.get("format") != FORMAT:
        raise RunError(f"{path}: run format {attrs.get('format')!r}, expected {FORMAT}")
    _check_attrs(path, attrs, frames.shape)
    steps, totals, checksums, aux_checksums = _frame_attrs(path, frame_attrs, frames.shape[0])
    if (aux_checksums is not None) != MaterialTable.from_dict(attrs["materials"]).has_aux:
        raise RunError(f"{path}: the frames' field 'aux_checksums' does not match the table "
                       "(a table with momentum keeps aux bytes, one without none)")  # fmt: skip
    return Run(path, attrs, steps, totals, checksums, int(frames.chunks[1]), aux_checksums)


def _is_count(value: object, least: int = 0) -> bool:
    """Whether ``value`` is a JSON integer (not a bool) from ``least`` up to
    :data:`~grainfall.core.MAX_STEP`."""
    return isinstance(value, int) and not isinstance(value, bool) and least <= value <= MAX_STEP


def _check_attrs(path: Path, attrs: dict, shape: tuple[int, ...]) -> None:
    """Refuse a run whose ``grainfall`` attributes lack a field a run relies on, or hold one
    of the wrong type: a :class:`RunError` naming the field."""

    def bad(field: str, expected: str) -> RunError:
        found = attrs.get(field, "nothing")
        return RunError(f"{path}: the run's field {field!r} is {found!r}, expected {expected}")

    grid = attrs.get("grid")
    if not (isinstance(grid, list) and len(grid) == 3 and all(_is_count(n, 1) for n in grid)):
        raise bad("grid", "3 integers >= 1 (nz, ny, nx)")
    if tuple(grid) != tuple(shape[1:]):
        raise RunError(f"{path}: the run's field 'grid' is {grid}, but its frames are "
                       f"{list(shape[1:])}")  # fmt: skip
    try:
        MaterialTable.from_dict(attrs.get("materials"))
    except (ValueError, TypeError) as exc:
        raise RunError(f"{path}: the run's field 'materials' is not a material table: {exc}"
                       ) from None  # fmt: skip
    if not (_is_count(attrs.get("seed")) and attrs["seed"] < 2**32):
        raise bad("seed", "an integer in 0..2**32-1")
    if not _is_count(attrs.get("every"), 1):
        raise bad("every", "an integer in 1..2**62")
    if not _is_count(attrs.get("steps")):  # a run the viewer saved at step 0 has 0
        raise bad("steps", "an integer in 0..2**62")
    if not isinstance(attrs.get("scene"), dict | None):
        raise bad("scene", "a scene table or null")
    for field in ("scene_name", "scene_dir", "backend", "version", "created"):
        if field in attrs and not isinstance(attrs[field], str):
            raise bad(field, "a string")


def _frame_attrs(path: Path, attrs: dict, frames: int):
    """The frames' ``steps``, ``source_totals`` and ``checksums``, checked: one per frame."""

    def bad(field: str, expected: str) -> RunError:
        return RunError(f"{path}: the frames' field {field!r} is not {expected}")

    steps = attrs.get("steps", [])
    if not (isinstance(steps, list) and all(_is_count(t) for t in steps)):
        raise bad("steps", "a list of integers >= 0")
    if any(a > b for a, b in itertools.pairwise(steps)):
        raise bad("steps", "a list of steps in order")
    if frames != len(steps):
        raise RunError(f"{path}: {len(steps)} frame steps recorded but {frames} frames")
    totals = attrs.get("source_totals", [{}] * len(steps))
    if not (isinstance(totals, list) and len(totals) == len(steps) and all(
        isinstance(d, dict) and all(isinstance(v, int) and not isinstance(v, bool)
                                    for v in d.values()) for d in totals
    )):  # fmt: skip
        raise bad("source_totals", "a table of integers per frame")
    lists = []
    for field in ("checksums", "aux_checksums"):
        checksums = attrs.get(field)
        if checksums is not None:
            if not (isinstance(checksums, list) and all(
                _is_count(c) or (isinstance(c, list) and all(_is_count(x) for x in c))
                for c in checksums
            )):  # fmt: skip
                raise bad(field, "a checksum (or a list of them) per frame")
            if len(checksums) != len(steps):
                raise RunError(f"{path}: {len(steps)} frame steps recorded but "
                               f"{len(checksums)} {field}")  # fmt: skip
            checksums = list(checksums)
        lists.append(checksums)
    return list(steps), list(totals), *lists


def update_attrs(path: str | Path, **changes: Any) -> None:
    """Change fields of a run's ``grainfall`` attributes (one atomic metadata write)."""
    group = _zarr().open_group(str(path), mode="r+")
    group.attrs["grainfall"] = {**group.attrs["grainfall"], **changes}


def _stored_totals(totals: dict[str, int]) -> dict[str, int]:
    """A frame's source totals as a run stores them: the materials whose total is not 0."""
    return {name: int(v) for name, v in totals.items() if v}


def resume_point(run: Run, from_frame: int | None) -> int:
    """The frame a run resumes from (its last, or ``from_frame``), checked: in range and
    intact (else an error naming the last good frame)."""
    if not run.steps:
        raise RunError(f"{run.path}: has no complete frame to resume from")
    k = len(run) - 1 if from_frame is None else from_frame
    if not 0 <= k < len(run):
        raise RunError(f"{run.path}: --from-frame {k} is out of range (0..{len(run) - 1})")
    try:
        run.frame(k)
    except RunError as exc:
        good = run.last_good()
        hint = "" if good is None else f"; resume from frame {good} with --from-frame {good}"
        raise RunError(f"{exc}{hint}") from None
    return k


def drop_after(run: Run, k: int) -> None:
    """Drop the frames of ``run`` after frame ``k``: one atomic metadata write (``run``
    follows)."""
    keep = k + 1
    if keep >= len(run):
        return
    run.steps, run.source_totals = run.steps[:keep], run.source_totals[:keep]
    if run.checksums is not None:
        run.checksums = run.checksums[:keep]
    if run.aux_checksums is not None:
        run.aux_checksums = run.aux_checksums[:keep]
    meta_path = run.path / "frames" / "zarr.json"
    meta = json.loads(meta_path.read_text())
    meta["shape"][0] = keep
    meta["attributes"].update(steps=run.steps, source_totals=run.source_totals)
    for field in ("checksums", "aux_checksums"):
        if getattr(run, field) is not None:
            meta["attributes"][field] = getattr(run, field)
    write_atomic(meta_path, json.dumps(meta))
    if run.has_aux:  # after the commit: aux holds at least the frames committed
        _set_length(run.path / "aux" / "zarr.json", keep)


def _set_length(meta_path: Path, frames: int) -> None:
    """Set the frame count of the array whose metadata is ``meta_path`` (an atomic write)."""
    meta = json.loads(meta_path.read_text())
    meta["shape"][0] = frames
    write_atomic(meta_path, json.dumps(meta))


class RunWriter:
    """Appends frames to a run, on a background thread. Use as a context manager.

    The store is created by zarr; frames are then appended by writing what zarr would write,
    as the zarr v3 format defines it: the chunk (the frame's bytes as a zstd frame, from
    :mod:`grainfall.io.zstd` on the calling thread's cores) at ``frames/K.0.0.0``, then
    ``frames/zarr.json`` with the new shape and the frame's step. Going through zarr's own
    writer costs several milliseconds a frame, longer than the steps between two frames of a
    small grid. The metadata write is atomic (temporary file, then rename) and is the commit:
    a plain zarr reader always sees complete frames. A run with aux bytes writes each frame's
    aux chunk and ``aux/zarr.json`` before that commit, so ``aux`` holds every frame that
    ``frames`` does.
    """

    def __init__(
        self,
        path: Path,
        steps: list[int],
        totals: list[dict],
        checksums: list | None,
        background: bool = True,
        lock: RunLock | None = None,
        aux_checksums: list | None = None,
    ) -> None:
        """``lock``: the writer's hold on ``path`` (released by :meth:`close`); taken here
        when None, unless ``background`` is false (a :class:`PartWriter`, whose rank 0
        holds it). ``aux_checksums``: those of the frames so far, in a run with aux bytes."""
        self.path = path
        self._lock = lock if lock is not None or not background else RunLock(path)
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
            self._release()
            raise RunError(f"{path}: frames are not stored the way grainfall writes them")
        self._encoder = zstd.Encoder()
        self.chunk_layers = int(self._meta["chunk_grid"]["configuration"]["chunk_shape"][1])
        self._single = self.chunk_layers >= self._meta["shape"][1]  # one file a frame
        self._steps = list(steps)
        self._totals = list(totals)
        # a run written before frames had checksums stays without them as it grows
        self._checksums = None if checksums is None and steps else list(checksums or [])
        self._aux_meta_path = path / "aux" / "zarr.json"
        self._aux_checksums = list(aux_checksums or []) if self._aux_meta_path.exists() else None
        self._queue: queue.Queue = queue.Queue(maxsize=2)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="grainfall-run-writer", daemon=True)
        if background:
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
        first: tuple | None = None,
    ) -> RunWriter:
        """Start a new run at ``path`` with grid ``shape``, the ``grainfall`` attributes and
        the material table of its cells (the default table if None); ``first`` is the first
        frame ``(step, cells, source totals)``, with its aux bytes after them for a table
        with aux bytes, committed before this returns.

        With ``overwrite``, an existing run at ``path`` is replaced only once the new one has
        committed its first frame (it is built in a hidden folder beside it until then)."""
        path = Path(path)
        build, old_lock = cls._prepare(path, shape, attrs, materials, overwrite, 0)
        writer = cls(build, [], [], [], lock=RunLock(build))
        try:
            if first is not None:
                writer._write_chunks(*writer._frame_item(*first))
                writer._commit()
            if old_lock is not None:
                cls._replace(path, build, old_lock)
                writer._move_to(path)
        except BaseException as exc:
            writer._release()
            if old_lock is None or path.exists():  # else both copies stay, for the user
                shutil.rmtree(build, ignore_errors=True)  # the new store only
            if old_lock is not None:
                old_lock.release()
            if isinstance(exc, OSError):
                raise RunError(f"{path}: cannot write the run's first frame: "
                               f"{exc.strerror or exc}") from None  # fmt: skip
            raise
        return writer

    @classmethod
    def _prepare(cls, path: Path, shape, attrs, materials, overwrite: bool, chunk_layers: int):
        """Create the store where the new run is built: ``(folder, old run's lock)``, a
        hidden folder beside ``path`` and the hold on the run it replaces, if any (a run that
        another process writes is never replaced)."""
        old_lock = None
        if path.exists():
            if not overwrite:
                raise RunError(f"{path}: already exists (choose another --out, or --overwrite)")
            open_run(path)  # only ever replace something that is a grainfall run
            old_lock = RunLock(path)
        build = path.with_name(f".{path.name}.new-{os.getpid()}") if old_lock else path
        try:
            if old_lock and build.exists():
                shutil.rmtree(build)
            cls._create_store(build, shape, attrs, materials, chunk_layers)
        except OSError as exc:
            if old_lock:
                old_lock.release()
            raise RunError(f"{path}: cannot create the run: {exc.strerror or exc}") from None
        return build, old_lock

    @staticmethod
    def _replace(path: Path, build: Path, old_lock: RunLock) -> None:
        """Put the new run ``build`` (with its first frame) in place of the one at ``path``,
        in one step where the system allows (:func:`grainfall.files.replace_folder`)."""
        try:
            replace_folder(path, build, path.with_name(f".{path.name}.old-{os.getpid()}"))
        finally:
            old_lock.release()

    @staticmethod
    def _create_store(path: Path, shape, attrs, materials, chunk_layers: int = 0) -> None:
        zarr = _zarr()
        group = zarr.open_group(str(path), mode="w-")
        table = default() if materials is None else materials
        group.attrs["grainfall"] = {
            **attrs,
            "format": FORMAT,
            "grid": list(shape),
            "materials": table.to_dict(),
        }
        names = {"frames": {"steps": [], "source_totals": [], "checksums": []}}
        if table.has_aux:
            names["frames"]["aux_checksums"] = []
            names["aux"] = {}
        for name, attributes in names.items():
            group.create_array(
                name,
                shape=(0, *shape),
                chunks=(1, min(chunk_layers or shape[0], shape[0]), *shape[1:]),
                dtype="uint8",
                compressors=zarr.codecs.ZstdCodec(level=1),
                fill_value=0,
                dimension_names=("frame", "z", "y", "x"),
                attributes=attributes,
                # chunk (K, J) is the file NAME/K.J.0.0: no folders to create
                chunk_key_encoding={"name": "v2", "separator": "."},
            )

    @classmethod
    def resume(
        cls, path: str | Path, from_frame: int | None = None,
        before_dropping: Callable[[Run, int], Any] | None = None,
    ) -> tuple[RunWriter, Run]:  # fmt: skip
        """Reopen a run to append to it after its last frame, or after ``from_frame`` (the
        frames after it are dropped). A missing or damaged frame to resume from is an error
        that names the last good frame; a run that another process writes is refused.

        ``before_dropping(run, k)`` runs once the run is checked and held, before anything
        changes: whatever may still refuse the resume (the backend, the simulation built
        from frame ``k``) belongs there, so that a refusal leaves the run as it was."""
        run = open_run(path)
        if not os.access(run.path / "frames", os.W_OK):
            raise RunError(f"{run.path}: the run cannot be written (read-only?), so it cannot "
                           "be resumed there: copy it to a folder that can")  # fmt: skip
        lock = RunLock(run.path)
        try:
            k = resume_point(run, from_frame)
            if before_dropping is not None:
                before_dropping(run, k)
            drop_after(run, k)
            writer = cls(run.path, run.steps, run.source_totals, run.checksums, lock=lock,
                         aux_checksums=run.aux_checksums)  # fmt: skip
            return writer, run
        except BaseException:
            lock.release()
            raise

    def append(
        self, t: int, cells: np.ndarray, source_totals: dict[str, int],
        aux: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """Compress frame ``cells`` of step ``t`` (and its ``aux`` bytes, in a run that keeps
        them) and queue it for writing."""
        self._raise_if_failed()
        self._queue.put(self._frame_item(t, cells, source_totals, aux))

    def _frame_item(self, t, cells, source_totals, aux=None, lo: int = 0) -> tuple:
        """What :meth:`_write_chunks` takes for a frame: its step, chunks, totals and aux
        chunks (None in a run without aux bytes); ``cells`` and ``aux`` are grid layers from
        ``lo``."""
        if (aux is not None) != (self._aux_checksums is not None):
            raise ValueError(
                f"{self.path}: a frame of this run needs aux bytes"
                if aux is None else f"{self.path}: this run keeps no aux bytes"
            )  # fmt: skip
        aux_chunks = None if aux is None else self._encode(aux, lo)
        return int(t), self._encode(cells, lo), _stored_totals(source_totals), aux_chunks

    def _encode(self, cells: np.ndarray, lo: int) -> dict[int, bytes]:
        """The chunk files of ``cells``, grid layers from ``lo`` (a multiple of the chunk
        depth): chunk index -> compressed bytes."""
        depth = self.chunk_layers
        chunks = {}
        for a in range(0, len(cells), depth):
            chunk = np.ascontiguousarray(cells[a : a + depth])
            if len(chunk) < depth and not self._single:  # zarr stores an edge chunk whole
                chunk = np.concatenate([chunk, np.zeros((depth - len(chunk), *chunk.shape[1:]),
                                                        dtype=chunk.dtype)])  # fmt: skip
            chunks[(lo + a) // depth] = self._encoder.encode(chunk)
        return chunks

    def _work(self) -> None:
        """Write chunks as they come; commit them at most every ``COMMIT_SECONDS``."""
        pending, last_commit = False, time.monotonic()
        while True:
            wait = max(0.0, last_commit + COMMIT_SECONDS - time.monotonic()) if pending else None
            try:
                item = self._queue.get(timeout=wait)
            except queue.Empty:
                item = None  # time to commit what was written
            asked = item[1] if isinstance(item, tuple) and item[0] is _COMMIT else None
            try:
                if item is not None and item is not _SENTINEL and asked is None:
                    if self._error is None:
                        self._write_chunks(*item)
                        pending = True
                due = time.monotonic() - last_commit >= COMMIT_SECONDS
                now = item is None or item is _SENTINEL or asked is not None or due
                if pending and now and self._error is None:
                    self._commit()
                    pending, last_commit = False, time.monotonic()
            except BaseException as exc:  # reported to the stepping thread
                self._error = exc
            if asked is not None:
                asked.set()
            if item is _SENTINEL:
                return

    def commit_now(self) -> None:
        """Return once every frame appended so far is committed; a failure to write one is
        raised here (a :class:`RunError`), not only at the next :meth:`append`."""
        if self._thread.is_alive():
            done = threading.Event()
            self._queue.put((_COMMIT, done))
            done.wait()
        self._raise_if_failed()

    def _write_chunks(
        self, t: int, chunks: dict[int, bytes], totals: dict[str, int],
        aux_chunks: dict[int, bytes] | None = None,
    ) -> None:  # fmt: skip
        """Write the next frame's ``chunks`` (chunk index -> bytes), and its aux chunks in a
        run with aux bytes, and note its step."""
        self._steps.append(t)
        self._totals.append(totals)
        k = len(self._steps) - 1
        checksums = self._write_files(k, chunks)
        if self._checksums is not None:
            self._checksums.append(checksums[0] if self._single else checksums)
        if self._aux_checksums is not None:
            checksums = self._write_files(k, aux_chunks, "aux")
            self._aux_checksums.append(checksums[0] if self._single else checksums)

    def _write_files(self, k: int, chunks: dict[int, bytes], array: str = "frames") -> list[int]:
        """Write frame ``k``'s ``chunks`` of ``array``; their CRC-32s in chunk order."""
        # Written in place: until a commit counts it, frame k is not part of the array, so a
        # half-written one is never read (and is overwritten on resume).
        for j, chunk in chunks.items():
            name = f"{k}.0.0.0" if self._single else f"{k}.{j}.0.0"
            (self.path / array / name).write_bytes(chunk)
        return [zlib.crc32(chunks[j]) for j in sorted(chunks)]

    def _commit(self) -> None:
        """Make the chunks written so far part of the array: one atomic metadata write (the
        aux array's first, where there is one)."""
        if self._aux_checksums is not None:
            _set_length(self._aux_meta_path, len(self._steps))
        self._meta["shape"][0] = len(self._steps)
        self._meta["attributes"].update(steps=self._steps, source_totals=self._totals)
        for field, values in (("checksums", self._checksums),
                              ("aux_checksums", self._aux_checksums)):  # fmt: skip
            if values is not None:
                self._meta["attributes"][field] = values
        write_atomic(self._meta_path, json.dumps(self._meta))

    def _move_to(self, path: Path) -> None:
        """The store was renamed to ``path`` (only while nothing is queued)."""
        self.path = path
        self._meta_path = path / "frames" / "zarr.json"
        self._aux_meta_path = path / "aux" / "zarr.json"

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise RunError(f"{self.path}: writing a frame failed: {self._error}") from self._error

    @property
    def steps(self) -> list[int]:
        """Steps of the frames written so far (call after :meth:`close` for all of them)."""
        return list(self._steps)

    def close(self) -> None:
        """Write every queued frame, stop the writer and let the run go."""
        try:
            if self._thread.is_alive():
                self._queue.put(_SENTINEL)
                self._thread.join()
        finally:
            self._release()
        self._raise_if_failed()

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def on_root(comm, work: Callable[[], Any]) -> Any:
    """``work()`` on rank 0, its result (or its error, raised) on every process."""
    result = error = None
    if comm.Get_rank() == 0:
        try:
            result = work()
        except GrainfallError as exc:
            error = exc
    result, error = comm.bcast((result, error), root=0)
    if error is not None:
        raise error
    return result


class PartWriter(RunWriter):
    """Appends frames to a run from every process of a distributed run at once (collective
    calls): each writes the chunk files of its own layers, then rank 0, with every checksum
    gathered, commits the frame. A job killed at any moment keeps every committed frame."""

    def __init__(self, path, steps, totals, checksums, comm=None, lo: int = 0,
                 lock: RunLock | None = None,
                 aux_checksums: list | None = None) -> None:  # fmt: skip
        """``lock``: rank 0's hold on the run (None on the other processes);
        ``aux_checksums``: as for :class:`RunWriter`."""
        super().__init__(path, steps, totals, checksums, background=False, lock=lock,
                         aux_checksums=aux_checksums)  # fmt: skip
        self.comm, self.lo = comm, lo
        if lo % self.chunk_layers:
            raise RunError(f"{path}: layer {lo} does not start a chunk of the run's frames")

    @classmethod
    def create(cls, path, shape, attrs, *, materials=None, overwrite=False, first=None,
               comm=None, lo: int = 0, chunk_layers: int = 0) -> PartWriter:  # fmt: skip
        """:meth:`RunWriter.create` by every process, ``first`` being this process's part of
        the first frame, its layers from ``lo``, in chunks of ``chunk_layers``."""
        path = Path(path)
        held: dict[str, RunLock | None] = {}

        def prepare() -> tuple[Path, bool]:
            build, held["old"] = cls._prepare(path, shape, attrs, materials, overwrite,
                                              chunk_layers)  # fmt: skip
            held["new"] = RunLock(build)
            return build, held["old"] is not None

        build, replacing = on_root(comm, prepare)
        writer = cls(build, [], [], [], comm, lo, lock=held.get("new"))
        writer.append(*first)
        if replacing:
            on_root(comm, lambda: cls._replace(path, build, held["old"]))
            writer._move_to(path)
        return writer

    def append(
        self, t: int, cells: np.ndarray, source_totals: dict[str, int],
        aux: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """Write this process's layers ``cells`` of the frame of step ``t`` (and their
        ``aux`` bytes, in a run that keeps them) and commit it (``source_totals``: the whole
        run's, as every process has them)."""
        k = len(self._steps)
        _, chunks, totals, aux_chunks = self._frame_item(t, cells, source_totals, aux, self.lo)
        try:
            mine = self._write_files(k, chunks)
            mine_aux = None if aux_chunks is None else self._write_files(k, aux_chunks, "aux")
            failure = None
        except OSError as exc:
            mine, mine_aux, failure = [], [], f"{exc.strerror or exc}"
        gathered = self.comm.gather((mine, mine_aux, failure), root=0)
        self._steps.append(int(t))
        self._totals.append(totals)

        def commit():
            failures = [f for *_, f in gathered if f]
            if failures:
                raise RunError(f"{self.path}: writing frame {k} failed: {failures[0]}")
            for kept, at in ((self._checksums, 0), (self._aux_checksums, 1)):
                if kept is not None:
                    checksums = [c for part in gathered for c in part[at]]
                    kept.append(checksums[0] if self._single else checksums)
            self._commit()

        on_root(self.comm, commit)

    def close(self) -> None:
        """Nothing is queued: every frame is committed when :meth:`append` returns."""


def run_attrs(
    name: str, scene: dict | None, scene_dir: str | Path, seed: int, backend: str, every: int,
    steps: int,
) -> dict[str, Any]:  # fmt: skip
    """The ``grainfall`` attributes of a new run: what made it (the scene as a dict, where
    its files are, the seed, the backend) and its schedule (a frame every ``every`` steps up
    to ``steps``), which :func:`resume` follows."""
    return {
        "version": _version(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "scene_name": name,
        "scene": scene,
        "scene_dir": str(Path(scene_dir).resolve()),
        "seed": seed,
        "backend": backend,
        "every": every,
        "steps": steps,
    }


def check_schedule(steps: int, every: int) -> None:
    """Refuse a schedule of frames (``every``) up to a target (``steps``) outside 1..2**62."""
    for name, value in (("steps", steps), ("every", every)):
        if not _is_count(value, 1):
            raise InputError(f"{name} must be an integer in 1..2**62, got {value!r}")


def _version() -> str:
    from .. import __version__

    return __version__
