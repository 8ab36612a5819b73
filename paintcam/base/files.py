"""Writing files atomically: a temp file in the same folder, fsync, then rename.

A reader never sees a half-written file: it sees the old file or the new one. A folder of files (a robot
program in parts) is written whole the same way: a temp folder beside it, then swapped in.

What a writer killed mid-write leaves (``.<name>.<pid>.<hex>.tmp``, ``.<name>.<pid>.<hex>.old``) is
swept by the next write into the same folder once that pid is gone. Files are created 0666 and folders
0777, less the umask (and a default ACL), as ``open()`` and ``mkdir()`` make them: the kernel applies it,
so the umask is never read or changed here.
"""

from __future__ import annotations

import ctypes
import errno
import io
import json
import os
import re
import secrets
import shutil
import signal
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

__all__ = ["atomic_write_bytes", "die_with_parent", "replace_folder", "sweep_temporaries", "temp_folder_for",
           "write_figure", "write_folder", "write_json", "write_npz", "write_png"]

_TEMP = re.compile(r"\.(?P<name>.+)\.(?P<pid>[0-9]+)\.[0-9a-f]{8}\.(?P<kind>tmp|old)")
_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)


def _temp_path(path: Path, kind: str = "tmp") -> Path:
    return path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.{kind}"


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:   # EPERM: someone else's process
        return True
    return True


def sweep_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporaries that writers killed mid-write left in ``folder`` (only those whose process
    is gone); a folder moved aside as ``.old`` whose replacement never arrived is put back. Returns what
    was removed or restored."""
    folder = Path(folder)
    done: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except FileNotFoundError:
        return done
    for entry in entries:
        m = _TEMP.fullmatch(entry.name)
        if m is None or _alive(int(m["pid"])):
            continue
        try:
            if m["kind"] == "old" and not os.path.lexists(folder / m["name"]):
                os.replace(entry.path, folder / m["name"])
            elif entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
            else:
                os.unlink(entry.path)
        except OSError:   # another sweeper was first, or not ours to remove (a sticky shared folder)
            continue
        done.append(Path(entry.path))
    return done


def _write_new(path: Path, data: bytes) -> None:
    # mode 0666: the kernel applies the umask (mkstemp would make it 0600)
    with os.fdopen(os.open(path, _FLAGS, 0o666), "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_temporaries(path.parent)
    while True:
        tmp = _temp_path(path)
        try:
            _write_new(tmp, data)
            break
        except FileExistsError:
            continue
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def die_with_parent(parent_pid: int) -> None:
    """A worker process's initializer: on Linux, SIGKILL this process when ``parent_pid`` (the process that
    started it) dies, so that a command killed mid-write leaves no worker behind that writes on into a
    folder the next command is writing."""
    if not sys.platform.startswith("linux"):
        return
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (AttributeError, OSError):
        return
    pr_set_pdeathsig = 1
    prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:   # it died before the prctl
        os._exit(1)


def write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode("utf-8"))


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write a uint8 or uint16 array (row 0 = top) as PNG."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path}")
    return atomic_write_bytes(path, buf.tobytes())


def write_figure(path: str | Path, fig) -> Path:
    """Save a matplotlib figure as PNG, then close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return atomic_write_bytes(path, buf.getvalue())


def temp_folder_for(folder: str | Path) -> Path:
    """A new empty folder beside ``folder`` (same file system), to fill and then put in its place with
    :func:`replace_folder`; mode 0777 less the umask (mkdtemp would make it 0700)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    sweep_temporaries(folder.parent)
    while True:
        tmp = _temp_path(folder)
        try:
            tmp.mkdir(0o777)
            return tmp
        except FileExistsError:
            continue


def write_folder(folder: str | Path, files: dict[str, bytes]) -> list[Path]:
    """Replace ``folder`` whole by one holding ``files`` (name: content): a reader sees the old complete
    folder or the new complete one, never a half-written file. Returns the files' paths."""
    folder = Path(folder)
    tmp = temp_folder_for(folder)
    try:
        for name, data in files.items():
            _write_new(tmp / name, data)
        _fsync_dir(tmp)
        replace_folder(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [folder / n for n in files]


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:   # not on every platform
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` in one step (Linux renameat2 RENAME_EXCHANGE); False where it is not offered."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):   # glibc < 2.28, musl
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def replace_folder(new: str | Path, folder: str | Path) -> Path:
    """Put the complete folder ``new`` (beside ``folder``, on the same file system) in ``folder``'s place.
    On Linux the two are swapped in one rename, and the old one is removed: a reader, or a kill, sees the
    old folder or the new one whole. Elsewhere the old one is renamed aside first (``.old``; for an instant
    there is none, and if the writer is killed then, the next write puts it back)."""
    new, folder = Path(new), Path(folder)
    sweep_temporaries(folder.parent)
    if folder.exists() and not folder.is_symlink() and _exchange(new, folder):
        shutil.rmtree(new, ignore_errors=True)   # now the old folder; if killed here, swept next time
        return folder
    old = None
    if folder.exists():
        old = _temp_path(folder, "old")
        os.replace(folder, old)
    os.replace(new, folder)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return folder
