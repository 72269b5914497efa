"""The ``grainfall`` command line: run scenes, keep and resume runs, look at them, benchmark.

grainfall run                         # the bowl scene, written to ./bowl.zarr
grainfall run hourglass --size 48 --steps 2000 --every 50 --png end.png --video all.mp4
grainfall run my-scene.toml --out my-run.zarr
grainfall run --resume bowl.zarr      # continue a stopped run, bit for bit
grainfall scenes                      # the built-in scenes
grainfall info bowl.zarr
grainfall render bowl.zarr --frames 0 5 10 --png moments.png
grainfall export bowl.zarr --mesh bowl.glb --vox bowl.vox
grainfall export bowl.zarr --vtk bowl-paraview   # a ParaView time series
grainfall view pile                   # in the browser
grainfall bench --sizes 32 64 128
grainfall validate --quick            # the physics against the literature: report.md
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import math
import os
import signal
import sys
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import __version__, backends, distributed, recording, rules, scenes
from .backends.cores import fixed_threads
from .core import MAX_STEP
from .errors import GrainfallError, InputError
from .files import write_atomic
from .io import runs
from .io.runs import open_run
from .materials import MaterialTable
from .scenes import Scene, SceneError
from .simulation import counts

MAX_SIDE = 8192  # pixels along a picture's side; more would take minutes and gigabytes
#: The largest grid side a command accepts (a built-in scene of this size needs 2**45 cells).
MAX_GRID = 1 << 15
DEFAULT_STEPS = 600
DEFAULT_EVERY = 25


def main(argv: list[str] | None = None) -> int:
    """Errors a user can cause (:class:`~grainfall.errors.GrainfallError`) are one line and
    exit 2; anything else is a bug and keeps its traceback (Ctrl-C outside a run's own handling
    is left to :mod:`grainfall.__main__`)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        fixed_threads()  # a bad setting is refused before any work
        return args.func(args)
    except GrainfallError as exc:
        print(f"grainfall: error: {exc}", file=sys.stderr)
        _end_every_process(2)
        return 2
    except OSError as exc:  # a folder or disk that refuses a write, found only then
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"grainfall: error: {where}{exc.strerror or exc}", file=sys.stderr)
        _end_every_process(2)
        return 2
    except MemoryError:
        print("grainfall: error: not enough memory for this grid (try a smaller --size)",
              file=sys.stderr)  # fmt: skip
        _end_every_process(2)
        return 2
    except BaseException:
        if "mpi4py.MPI" in sys.modules:
            traceback.print_exc()
            _end_every_process(1)
        raise


def _end_every_process(code: int) -> None:
    """In a distributed run, end every process with this one: the others would otherwise
    wait for it forever."""
    if "mpi4py.MPI" in sys.modules:
        from mpi4py import MPI

        if MPI.Is_initialized() and MPI.COMM_WORLD.Get_size() > 1:
            sys.stderr.flush()
            MPI.COMM_WORLD.Abort(code)


def integer(least: int, most: int) -> Callable[[str], int]:
    """An argparse type: an integer in ``least .. most``, else one line saying so."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not least <= value <= most:
            top = "2**62" if most == MAX_STEP else str(most)
            raise argparse.ArgumentTypeError(f"expected an integer in {least}..{top}, got {text}")
        return value

    return parse


def real(least: float, most: float) -> Callable[[str], float]:
    """An argparse type: a finite number in ``least .. most`` (never NaN or infinite)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(value) and least <= value <= most):
            raise argparse.ArgumentTypeError(f"expected a number in {least:g}..{most:g}, "
                                             f"got {text}")  # fmt: skip
        return value

    return parse


COUNT = integer(1, MAX_STEP)
STEP = integer(0, MAX_STEP)
SIZE = integer(1, MAX_GRID)
SEED = integer(0, 2**32 - 1)
FRAME = integer(-MAX_STEP, MAX_STEP)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``--help`` still shows the usage)."""

    def error(self, message: str):
        raise InputError(f"{self.prog}: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    """The ``grainfall`` command line: one sub-command per task, each added by its own
    function."""
    parser = OneLineParser(
        prog="grainfall", description="Sand, liquids and gases in 3D with a block automaton."
    )
    parser.add_argument("--version", action="version", version=f"grainfall {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run_command(sub)
    _add_render_command(sub)
    _add_export_command(sub)
    _add_view_command(sub)
    _add_web_command(sub)
    _add_scenes_command(sub)
    _add_info_command(sub)
    _add_validate_command(sub)
    _add_bench_command(sub)
    return parser


def _add_run_command(sub) -> None:
    """The ``run`` command's arguments."""
    run = sub.add_parser("run", help="run a scene and save it as a run (zarr)")
    run.add_argument(
        "scene", nargs="?", default="bowl", help="a built-in scene or a .toml file (bowl)"
    )
    run.add_argument("--size", type=SIZE, help="size of a built-in scene (its default)")
    run.add_argument("--steps", type=COUNT, help=f"total steps of the run ({DEFAULT_STEPS})")
    run.add_argument("--backend", default="auto", help="backend name, or auto (auto)")
    run.add_argument("--seed", type=SEED, help="random seed, 0 .. 2**32-1 (0)")
    run.add_argument("--out", type=Path, help="run folder (SCENE.zarr in this folder)")
    run.add_argument("--every", type=COUNT, help=f"save a frame every E steps ({DEFAULT_EVERY})")
    run.add_argument("--resume", type=Path, metavar="RUN", help="continue a stopped run")
    run.add_argument(
        "--from-frame", type=STEP, metavar="K",
        help="with --resume: continue from frame K, dropping the frames after it",
    )  # fmt: skip
    run.add_argument("--overwrite", action="store_true", help="replace an existing --out run")
    add_momentum_option(run)
    add_picture_options(run)
    run.set_defaults(func=cmd_run)


def add_momentum_option(parser) -> None:
    """``--momentum``, for the commands that step a scene."""
    parser.add_argument(
        "--momentum", action="store_true", help="falling grains and liquids accelerate"
    )


def _add_render_command(sub) -> None:
    """The ``render`` command's arguments."""
    render = sub.add_parser("render", help="pictures of a saved run: a PNG of a frame, an MP4")
    render.add_argument("run", type=Path)
    render.add_argument("--frame", type=FRAME, default=-1, help="frame for --png (the last)")
    render.add_argument(
        "--frames", type=FRAME, nargs="+", metavar="K", help="several frames side by side in --png"
    )
    add_picture_options(render)
    render.set_defaults(func=cmd_render)


def _add_export_command(sub) -> None:
    """The ``export`` command's arguments."""
    export = sub.add_parser(
        "export", help="a frame as a mesh or a voxel file; every frame for ParaView or Blender"
    )
    export.add_argument("run", type=Path)
    export.add_argument("--frame", type=FRAME, default=-1, help="which frame (the last)")
    export.add_argument("--mesh", type=Path, help="smooth surfaces: .glb, .ply, .obj or .stl")
    export.add_argument("--vox", type=Path, help="MagicaVoxel .vox")
    export.add_argument("--npy", type=Path, help="numpy .npy (uint8, (nz, ny, nx))")
    export.add_argument(
        "--vtk", type=Path, metavar="DIR",
        help="every frame as a ParaView time series: DIR/RUN_K.vti and DIR/RUN.pvd",
    )  # fmt: skip
    export.add_argument(
        "--mesh-sequence", type=Path, metavar="DIR",
        help="every frame as coloured surface meshes for Blender: DIR/MATERIAL/RUN_K.ply",
    )  # fmt: skip
    export.set_defaults(func=cmd_export)


def _add_view_command(sub) -> None:
    """The ``view`` command's arguments."""
    view = sub.add_parser("view", help="watch and play with a simulation in the browser")
    view.add_argument("scene", nargs="?", default="bowl", help="a built-in scene, .toml or run")
    view.add_argument("--size", type=SIZE, help="size of a built-in scene")
    view.add_argument("--backend", default="auto")
    view.add_argument("--seed", type=SEED, default=0)
    view.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    view.add_argument(
        "--port", type=integer(0, 65535), default=8765, help="port (8765; 0 picks a free one)"
    )
    view.add_argument(
        "--out",
        type=Path,
        help="the run that the page's Save button adds frames to (SCENE-view.zarr)",
    )
    add_momentum_option(view)
    view.set_defaults(func=cmd_view)


def _add_web_command(sub) -> None:
    """The ``web`` command's arguments."""
    web = sub.add_parser(
        "web", help="a static site that steps a scene in the browser, or plays back a run"
    )
    web.add_argument("scene", help="a built-in scene, a .toml file, or a saved run")
    web.add_argument("--size", type=SIZE, help="size of a built-in scene")
    web.add_argument("--seed", type=SEED, default=0, help="random seed, 0 .. 2**32-1 (0)")
    web.add_argument("--out", type=Path, required=True, help="the site's folder")
    web.add_argument("--overwrite", action="store_true", help="replace a site written before")
    add_momentum_option(web)
    web.set_defaults(func=cmd_web)


def _add_scenes_command(sub) -> None:
    """The ``scenes`` command's arguments."""
    sc = sub.add_parser("scenes", help="list the built-in scenes")
    sc.add_argument(
        "--write", type=Path, metavar="DIR", help="also write each one as DIR/NAME.toml"
    )
    sc.add_argument("--size", type=SIZE, help="size of the written scenes (their defaults)")
    sc.set_defaults(func=cmd_scenes)


def _add_info_command(sub) -> None:
    """The ``info`` command's arguments."""
    info = sub.add_parser("info", help="describe a saved run")
    info.add_argument("run", type=Path)
    info.set_defaults(func=cmd_info)


def _add_validate_command(sub) -> None:
    """The ``validate`` command's arguments."""
    validate = sub.add_parser(
        "validate", help="measure the physics against the literature and write a report"
    )
    validate.add_argument("--quick", action="store_true", help="small grids (under a minute)")
    validate.add_argument("--out", type=Path, default=Path("validation"), help="(validation)")
    validate.add_argument("--backend", default="auto", help="backend name, or auto (auto)")
    validate.add_argument("--only", nargs="+", metavar="NAME", help="only these experiments")
    validate.add_argument(
        "--report", type=Path, metavar="PATH", help="where the report goes (OUT/report.md)"
    )
    validate.add_argument(
        "--strict", action="store_true", help="exit 1 when any measurement misses its reference"
    )
    validate.set_defaults(func=cmd_validate)


def _add_bench_command(sub) -> None:
    """The ``bench`` command's arguments."""
    bench = sub.add_parser("bench", help="the paper's benchmark: steps/s against grid size")
    bench.add_argument("--sizes", type=SIZE, nargs="+", default=[32, 48, 64, 96, 128, 192, 256])
    bench.add_argument("--trials", type=integer(1, 1000), default=3)
    bench.add_argument(
        "--seconds", type=real(0.01, 3600), default=1.0, help="timed seconds per trial"
    )
    bench.add_argument("--backend", default="auto")
    bench.add_argument("--out", type=Path, default=Path("bench"), help="folder for CSV and PNG")
    bench.set_defaults(func=cmd_bench)


def add_picture_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--png", type=Path, help="write a picture of the (last) frame")
    parser.add_argument("--video", type=Path, help="write an MP4 of every saved frame")
    parser.add_argument(
        "--fps", type=integer(1, 240), default=24, help="video frames per second (24)"
    )
    parser.add_argument("--width", type=integer(1, MAX_SIDE), default=640)
    parser.add_argument("--height", type=integer(1, MAX_SIDE), default=480)
    parser.add_argument(
        "--azimuth", type=real(-3600, 3600), default=35.0, help="camera, degrees (35)"
    )
    parser.add_argument(
        "--elevation", type=real(-89.9, 89.9), default=28.0, help="camera, degrees (28)"
    )
    parser.add_argument(
        "--distance", type=real(1e-3, 1e9), help="camera distance, cells (fits the grid)"
    )
    parser.add_argument(
        "--fov", type=real(1, 170), default=40.0, help="field of view, degrees (40)"
    )
    parser.add_argument(
        "--speed", action="store_true",
        help="colour cells by how fast they fall, to red at one cell per step (momentum)",
    )  # fmt: skip
    parser.add_argument(
        "--temperature", action="store_true",
        help="colour cells by temperature, blue at -40 C to red at 240 C (heat)",
    )  # fmt: skip


def check_picture_options(args: argparse.Namespace) -> None:
    """Refuse bad picture options before any work is done."""
    from .render import Camera

    if args.png and args.png.suffix.lower() != ".png":
        raise InputError(f"--png {args.png}: the file name must end in .png")
    if args.video and args.video.suffix.lower() != ".mp4":
        raise InputError(f"--video {args.video}: the file name must end in .mp4")
    for flag in ("png", "video"):
        check_output_folder(f"--{flag}", getattr(args, flag))
    for flag in ("speed", "temperature"):
        if getattr(args, flag) and not (args.png or args.video):
            raise InputError(
                f"--{flag} colours the pictures: give --png FILE and/or --video FILE.mp4"
            )
    if args.speed and args.temperature:
        raise InputError("--speed and --temperature: a picture is coloured by one of them")
    args.camera = Camera(args.azimuth, args.elevation, args.distance, args.fov)


def check_speeds(args: argparse.Namespace, table: MaterialTable, what: str) -> None:
    """Refuse --speed or --temperature, before any work, for a run or scene (``what``) whose
    table keeps no speeds or no temperatures."""
    if args.speed and not table.momentum:
        raise InputError(f"--speed: {what} keeps no speeds (its table has no momentum: run "
                         "the scene with --momentum)")  # fmt: skip
    if args.temperature and not table.has_heat:
        raise InputError(f"--temperature: {what} keeps no temperatures (no material of its "
                         "table has a conductivity)")  # fmt: skip


def check_output_folder(flag: str, path: Path | None) -> None:
    """Refuse, before any work, an output file whose folder does not exist or cannot be
    written (a read-only mount, say)."""
    if path is None:
        return
    if path.parent.exists() and not path.parent.is_dir():
        raise InputError(f"{flag} {path}: {path.parent} is a file, not a folder")
    if not path.parent.is_dir():
        raise InputError(f"{flag} {path}: the folder {path.parent} does not exist")
    check_writable(flag, path.parent)


def check_writable(flag: str, folder: Path) -> None:
    """Refuse, before any work, a folder this process cannot write in."""
    if not os.access(folder, os.W_OK):
        raise InputError(f"{flag}: the folder {folder} cannot be written (read-only?)")


def write_pictures(
    args: argparse.Namespace, run_path: Path, frames: tuple[int, ...] | list[int] = (-1,)
) -> None:
    """The --png of ``frames`` (side by side) and the --video of every frame of a saved run."""
    from . import render

    if not (args.png or args.video):
        return
    run = open_run(run_path)
    size = (args.width, args.height)
    check_speeds(args, run.materials, str(run.path))
    heat = rules.compile(run.materials).heat if args.temperature else None

    def picture(k: int) -> np.ndarray:
        speed = run.aux(k) if args.speed else None
        degrees = heat.degrees(run.frame(k), run.aux(k)) if heat is not None else None
        return render.image(run.frame(k), run.materials, args.camera, size, speed, degrees)

    if args.png:
        pixels = np.concatenate([picture(k) for k in frames], axis=1)
        render.save_png(pixels, args.png)
        steps = ", ".join(str(run.steps[k]) for k in frames)
        print(f"wrote {args.png} (step {steps})")
    if args.video:
        count = render.save_video(
            (picture(k) for k in range(len(run))), args.video, fps=args.fps, total=len(run)
        )
        print(f"wrote {args.video} ({count} frames)")


def _scene_options_only(args: argparse.Namespace) -> None:
    """Refuse the options that make a scene when a saved run was given."""
    for option, value in (("--size", args.size), ("--momentum", args.momentum or None)):
        if value is not None:
            raise InputError(f"{option} applies to scenes, not to saved runs")


def resolve_scene(name: str, size: int | None, momentum: bool = False) -> Scene:
    """A built-in scene by name, or a scene file by path; ``momentum`` turns momentum on."""
    path = Path(name)
    if name.endswith(".toml") or (path.exists() and name not in scenes.BUILTIN):
        if size is not None:
            raise SceneError(f"{path}: --size applies to built-in scenes; a file sets grid.size")
        scene = Scene.load(path)
    else:
        scene = scenes.builtin(name, size)
    if momentum and scene.materials.has_heat:
        raise InputError(
            f"--momentum: scene {scene.name} has heat, and a material table has momentum or "
            "heat, not both (a cell's one aux byte holds its fall or its energy)"
        )
    if momentum:
        scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    return scene


def fresh_run_path(name: str) -> Path:
    path = Path(f"{name}.zarr")
    k = 2
    while path.exists():
        path = Path(f"{name}-{k}.zarr")
        k += 1
    return path


def cmd_run(args: argparse.Namespace) -> int:
    check_picture_options(args)
    # under an MPI launcher (mpirun, srun) every process runs its own slab of the grid
    comm = distributed.world() if distributed.launched() else None
    root = comm is None or comm.Get_rank() == 0
    say = print if root else _quiet
    stop: list[int] = []
    previous = {
        s: signal.signal(s, lambda *_: stop.append(1)) for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        if args.resume:
            if (args.out or args.size or args.every or args.scene != "bowl" or args.overwrite
                    or args.momentum):  # fmt: skip
                raise InputError(
                    "--resume continues a run as it was: give only --steps, --backend or "
                    "--from-frame"
                )
            if args.seed is not None:
                raise InputError("--resume keeps the run's own seed: --seed does not apply")
            run = open_run(args.resume)
            check_speeds(args, run.materials, str(run.path))
            k = runs.resume_point(run, args.from_frame)  # a frame that cannot be read: refused
            total = args.steps or run.attrs["steps"]
            say(f"resuming {run.path} at step {run.steps[k]} of {total}{_on(comm)}")
            done = recording.resume(
                args.resume, args.steps, args.backend, from_frame=args.from_frame,
                stop=lambda: bool(stop), comm=comm,
            )  # fmt: skip
        else:
            if args.from_frame is not None:
                raise InputError("--from-frame applies to --resume")
            scene = resolve_scene(args.scene, args.size, args.momentum)
            check_speeds(args, scene.materials, f"scene {scene.name}")
            out = args.out or fresh_run_path(scene.name)
            check_output_folder("--out", out)
            backend = backends.resolve(args.backend).name
            total, every = args.steps or DEFAULT_STEPS, args.every or DEFAULT_EVERY
            nx, ny, nz = scene.size
            say(f"{scene.name}: {nx}x{ny}x{nz} cells, {total} steps on {backend}{_on(comm)}")
            done = recording.record(
                scene, out, total, every, backend=backend,
                seed=args.seed or 0, overwrite=args.overwrite, stop=lambda: bool(stop),
                comm=comm, pictures=bool(args.png or args.video),
            )  # fmt: skip
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    _summary(done, say)
    if root:
        write_pictures(args, done.path)
    if done.interrupted:
        say(
            f"stopped at step {done.sim.t}; continue with: grainfall run --resume {done.path}",
            file=sys.stderr,
        )
        return 130
    return 0


def _quiet(*args, **kwargs) -> None:
    """What a process of a distributed run other than rank 0 prints: nothing."""


def _on(comm) -> str:
    return "" if comm is None else f", {comm.Get_size()} processes"


def _summary(done: recording.Recording, say=print) -> None:
    sim, elapsed = done.sim, done.seconds
    steps = sim.t - done.first_step
    cells = sim.shape[0] * sim.shape[1] * sim.shape[2]
    rate = steps / elapsed if elapsed > 0 else float("inf")
    say(
        f"{steps} steps in {elapsed:.2f} s: {rate:.1f} steps/s, {rate * cells:.3g} cell updates/s; "
        f"{sim.awake_fraction:.1%} of the grid awake at the end (settled regions sleep)"
    )
    tally = sim.counts()
    say("counts: " + ", ".join(f"{k} {v:,}" for k, v in tally.items()))
    fed = {k: v for k, v in sim.source_totals.items() if v}
    if fed:
        say("emitters and drains: " + ", ".join(f"{k} {v:+,}" for k, v in fed.items()))
    say(f"saved {len(open_run(done.path))} frames to {done.path}")


def cmd_render(args: argparse.Namespace) -> int:
    check_picture_options(args)
    if not (args.png or args.video):
        raise InputError("render needs --png FILE and/or --video FILE.mp4")
    frames = args.frames or [args.frame]
    run = open_run(args.run)
    for k in frames:
        run.frame(k)  # a bad run or frame fails before any output
    write_pictures(args, args.run, frames)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .io import mesh, paraview, vox

    targets = [t for t in (args.mesh, args.vox, args.npy, args.vtk, args.mesh_sequence) if t]
    if not targets:
        raise InputError(
            "export needs --mesh FILE, --vox FILE, --npy FILE, --vtk DIR or --mesh-sequence DIR"
        )
    if args.mesh and args.mesh.suffix.lower() not in mesh.FORMATS:
        raise InputError(
            f"--mesh {args.mesh}: unknown format {args.mesh.suffix!r} "
            f"(expected {', '.join(mesh.FORMATS)})"
        )
    for flag, path, suffix in (("--vox", args.vox, ".vox"), ("--npy", args.npy, ".npy")):
        if path and path.suffix.lower() != suffix:
            raise InputError(f"{flag} {path}: the file name must end in {suffix}")
    for flag in ("mesh", "vox", "npy", "vtk", "mesh_sequence"):
        check_output_folder(f"--{flag.replace('_', '-')}", getattr(args, flag))
    for flag, folder in (("--vtk", args.vtk), ("--mesh-sequence", args.mesh_sequence)):
        if folder and folder.exists():
            raise InputError(f"{flag} {folder}: exists; choose a folder that does not")
    run = open_run(args.run)
    cells = run.frame(args.frame)
    step = run.steps[args.frame]

    def with_aux(k: int):  # ParaView's frames carry temperatures or speeds beside the cells
        return run.steps[k], run.frame(k), run.aux(k) if run.has_aux else None

    series = [
        (args.vtk, paraview.write_series, "open it in ParaView", with_aux),
        (args.mesh_sequence, mesh.write_sequence, "a folder of PLY files per material",
         lambda k: (run.steps[k], run.frame(k))),
    ]  # fmt: skip
    series = [entry for entry in series if entry[0]]
    damaged = run.check() if series else []
    if damaged:
        k, reason = damaged[0]
        raise InputError(f"{run.path}: frame {k} is {reason}; {series[0][0]} needs every frame")
    if args.mesh:
        count = mesh.export(args.mesh, cells, run.materials)
        print(f"wrote {args.mesh}: {count} meshes (step {step})")
    if args.vox:
        vox.write(args.vox, cells, run.materials)
        print(f"wrote {args.vox} (step {step})")
    if args.npy:
        buffer = io.BytesIO()
        np.save(buffer, cells)
        write_atomic(args.npy, buffer.getvalue())
        print(f"wrote {args.npy} (step {step})")
    for folder, write, what, frame in series:
        with tqdm(total=len(run), unit="frame", desc=folder.name, disable=None) as bar:
            frames = (frame(k) for k in range(len(run)))
            index = write(folder, frames, run.materials, run.path.stem,
                          progress=lambda k: bar.update(1))  # fmt: skip
        print(f"wrote {index} and {len(run)} frames beside it: {what}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from .viewer.server import serve

    path = Path(args.scene)
    if path.is_dir():
        _scene_options_only(args)
        source = open_run(path)  # the viewer names its damaged frames, if any
    else:
        source = resolve_scene(args.scene, args.size, args.momentum)
    save_to = None
    if isinstance(source, scenes.Scene):
        save_to = args.out or Path(f"{source.name}-view.zarr")
        check_output_folder("--out", save_to)
    elif args.out is not None:
        raise InputError("--out applies to scenes, not to saved runs")
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {args.host}: anyone who can reach it can use the viewer")
    serve(source, backend=args.backend, host=args.host, port=args.port, seed=args.seed,
          save_to=save_to)  # fmt: skip
    return 0


def cmd_web(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .viewer import bundle

    made = next(p for p in (args.out.parent, *args.out.parent.parents) if p.is_dir())
    check_writable("--out", made)  # the nearest folder that exists: the site is made in it
    path = Path(args.scene)
    if path.is_dir():
        _scene_options_only(args)
        run = open_run(path)
        with tqdm(total=len(run), unit="frame", desc="web", disable=None) as bar:
            files = bundle.run_files(run, progress=lambda k: bar.update(1))
            out = bundle.write_site(args.out, files, "run", overwrite=args.overwrite)
        what = f"playback of {path} ({len(run)} frames)"
    else:
        scene = resolve_scene(args.scene, args.size, args.momentum)
        files = bundle.scene_files(scene, args.seed)
        out = bundle.write_site(args.out, files, "scene", overwrite=args.overwrite)
        what = f"{scene.name} {'x'.join(map(str, scene.grid_shape[::-1]))}, stepped on the page"
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out}: {what}, {size / 1e6:.1f} MB; serve it with any static host, e.g.")
    print(f"  python -m http.server -d {out} 8000   (then open http://localhost:8000/)")
    return 0


def cmd_scenes(args: argparse.Namespace) -> int:
    if args.write:
        args.write.mkdir(parents=True, exist_ok=True)
        check_writable("--write", args.write)
    for name, factory in scenes.BUILTIN.items():
        scene = scenes.builtin(name, args.size)
        doc = " ".join((factory.__doc__ or "").split("\n\n")[0].split())  # its first paragraph
        size = "x".join(map(str, scene.size))
        print(f"{name:<10} {size:>12}  {doc}")
        if args.write:
            path = args.write / f"{name}.toml"
            size_arg = f" --size {args.size}" if args.size else ""
            scene.save(
                path,
                header=f"{doc}\nThe built-in scene {name!r}, as written by: "
                f"grainfall scenes --write DIR{size_arg}",
            )
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    run = open_run(args.run)
    a = run.attrs
    nz, ny, nx = run.shape
    print(f"run        {run.path}")
    print(f"scene      {a.get('scene_name', '?')}, {nx}x{ny}x{nz} cells")
    momentum = ", with momentum (aux bytes saved)" if run.materials.momentum else ""
    momentum += ", with heat (energies saved)" if run.materials.has_heat else ""
    print(f"materials  {', '.join(run.materials.names)}{momentum}")
    if run.materials.reactions:
        said = (
            f"{r} ({r.probability:g}" + (f", heat {r.heat:+d} units each)" if r.heat else ")")
            for r in run.materials.reactions
        )
        print(f"reactions  {', '.join(said)}")
    if run.materials.phase_changes:
        said = (f"{c} at {c.temperature:g} C" for c in run.materials.phase_changes)
        print(f"phases     {', '.join(said)}")
    print(f"seed       {a['seed']}, backend {a['backend']}, grainfall {a.get('version', '?')}")
    if run.steps:
        done = "complete" if run.steps[-1] >= a["steps"] else "stopped early"
        print(
            f"frames     {len(run)} (every {a['every']} steps), "
            f"steps {run.steps[0]}..{run.steps[-1]} of {a['steps']}: {done}"
        )
        problems = run.check()
        for what in ("missing", "damaged"):
            bad = [k for k, reason in problems if reason.startswith(what)]
            if bad:
                print(f"{what}: frame{'s' * (len(bad) > 1)} {', '.join(map(str, bad))}")
        bad = {k for k, _ in problems}
        good = next((k for k in range(len(run) - 1, -1, -1) if k not in bad), None)
        if good is not None:
            tally = counts(run.frame(good), run.materials)
            label = "last frame" if good == len(run) - 1 else f"frame {good}"
            print(f"{label:<10} " + ", ".join(f"{k} {v:,}" for k, v in tally.items()))
        if good is not None and good < len(run) - 1:  # the last frame cannot be resumed from
            print(f"resume from the last good frame with: grainfall run --resume {run.path} "
                  f"--from-frame {good}")  # fmt: skip
    else:
        print("frames     none yet")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from . import bench

    backend = backends.resolve(args.backend).name
    cases = [(n, k) for n in args.sizes for k in range(args.trials)]
    trials = [
        bench.measure(n, k, backend, args.seconds)
        for n, k in tqdm(cases, unit="trial", desc="bench", disable=None)
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = args.out / "bench.csv", args.out / "bench.png"
    bench.write_csv(trials, csv_path)
    bench.plot(trials, png_path, backend)
    print(f"bowl scene on the {backend} backend ({backends.available()[backend]})")
    print(bench.table(trials))
    a, b, r2 = bench.linear_fit(trials)
    print(f"time per step = {a * bench.NS_PER_MS:.4g} ns/cell * cells + {b:.3f} ms (R² = {r2:.4f})")
    print(f"paper: about {bench.PAPER_STEPS_PER_S:.0f} steps/s at about 1e6 cells")
    print(f"wrote {csv_path} and {png_path}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from . import validate

    backend = backends.resolve(args.backend).name
    results = validate.run(args.only, quick=args.quick, backend=backend)
    command = "grainfall validate" + " --quick" * args.quick + f" --out {args.out}"
    if args.report:
        command += f" --report {args.report}"
    if args.only:
        command += " --only " + " ".join(args.only)
    report = validate.write_report(results, args.out, command, args.report)
    width = max(len(r.name) for r in results)
    for r in results:
        verdict = "meets" if r.passed else "MISSES"
        print(f"{r.name:<{width}}  {r.value:>9.4g}  ref {r.reference:<7g} {verdict}  {r.unit}")
    missed = [r.name for r in results if not r.passed]
    print(f"{len(results) - len(missed)} of {len(results)} meet their reference; wrote {report}")
    return 1 if args.strict and missed else 0


if __name__ == "__main__":  # pragma: no cover
    from .__main__ import main as guarded_main

    sys.exit(guarded_main())
