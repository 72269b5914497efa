"""Writing files and folders so that a reader never sees half of one, with the modes the user's
umask asks for: the helpers every writer uses."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
import shutil
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from .errors import InputError

_UMASK_LOCK = threading.Lock()
#: ``renameat2``'s flag that swaps two paths in one step (Linux 3.15+).
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def umask() -> int:
    """The process's umask (read by setting it and setting it back, under a lock)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file beside it and a rename, so that
    ``path`` holds either its old content or all of the new (text is written as UTF-8). The
    file keeps the mode of the one it replaces; a new one gets ``0o666`` less the umask, as
    ``open`` would give it."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    try:
        mode = path.stat().st_mode & 0o7777
    except OSError:
        mode = 0o666 & ~umask()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)  # mkstemp makes it private
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def new_folder(folder: str | os.PathLike, what: str) -> Iterator[Path]:
    """Build a folder that must not exist yet: the block fills the temporary folder it is
    given, beside ``folder``, which is renamed into place when the block ends, or removed if
    it raises, so a failure leaves nothing half written. ``what`` names the folder in the
    one-line errors (``--vtk out``, say)."""
    folder = Path(folder)
    if folder.exists():
        raise InputError(f"{what}: exists; choose a folder that does not")
    if not folder.parent.is_dir():
        raise InputError(f"{what}: the folder {folder.parent} does not exist")
    build = Path(tempfile.mkdtemp(prefix=f".{folder.name}.new-", dir=folder.parent))
    try:
        yield build
        make_folder_public(build)
        build.rename(folder)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise


def make_folder_public(path: str | os.PathLike) -> None:
    """Give a folder made by ``tempfile.mkdtemp`` (private) the mode ``mkdir`` would:
    ``0o777`` less the umask."""
    os.chmod(path, 0o777 & ~umask())


def _exchange(a: Path, b: Path) -> bool:
    """Swap the paths ``a`` and ``b`` in one step (Linux ``renameat2``); False where the
    system or the file system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    rename = getattr(libc, "renameat2", None)
    if rename is None:
        return False
    if rename(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(a))


def replace_folder(target: Path, build: Path, hidden_old: Path) -> None:
    """Put the folder ``build`` where the folder ``target`` is and delete the old one. The
    two are swapped in one step where the system allows (so ``target`` always names one of
    them); elsewhere ``target`` moves to ``hidden_old`` first, and a process killed between
    the two renames leaves both copies there and at ``build``, where
    :func:`interrupted_copies` finds them."""
    if _exchange(build, target):
        shutil.rmtree(build, ignore_errors=True)
        return
    os.replace(target, hidden_old)
    os.replace(build, target)
    shutil.rmtree(hidden_old, ignore_errors=True)


def interrupted_copies(target: Path) -> list[Path]:
    """Hidden folders beside ``target`` that an interrupted :func:`replace_folder` (or a
    build) left, named ``.NAME.old-*`` or ``.NAME.new-*``."""
    parent = target.parent if str(target.parent) else Path(".")
    try:
        names = sorted(os.listdir(parent))
    except OSError:
        return []
    prefixes = (f".{target.name}.old-", f".{target.name}.new-")
    return [parent / n for n in names if n.startswith(prefixes)]
