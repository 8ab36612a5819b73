"""Writing files atomically: a temp file in the same folder, fsync, then rename.

A reader never sees a half-written file: it sees the old file or the new one.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

__all__ = ["atomic_write_bytes", "replace_folder", "write_figure", "write_json", "write_npz", "write_png"]


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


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


def replace_folder(new: str | Path, folder: str | Path) -> Path:
    """Put the complete folder ``new`` (beside ``folder``, on the same file system) in ``folder``'s place:
    the old one is renamed aside, ``new`` renamed in, the old one removed. A reader sees the old folder or
    the new one whole (or, for an instant between the two renames, none)."""
    new, folder = Path(new), Path(folder)
    old = None
    if folder.exists():
        old = folder.parent / f".{folder.name}.old.{os.getpid()}"
        shutil.rmtree(old, ignore_errors=True)
        os.replace(folder, old)
    os.replace(new, folder)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return folder
