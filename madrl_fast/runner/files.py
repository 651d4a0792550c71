"""Run-directory files written so that a crash never leaves a partial one.

Every file goes through :func:`atomic_write_bytes`: a temp file in the same directory, fsync,
``os.replace``, then an fsync of the directory, so readers see the old file or the complete new
one.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch


def atomic_write_bytes(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """Calls ``write(file)`` on a temp file next to ``path``, fsyncs it, then renames it over.

    On any error the temp file is removed and ``path`` is untouched.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def save_checkpoint(path: Path, checkpoint: dict[str, Any]) -> None:
    atomic_write_bytes(path, lambda f: torch.save(checkpoint, f))


def load_checkpoint(path: Path) -> dict[str, Any]:
    """``torch.load(path, weights_only=True)``; a damaged file raises ``ValueError`` naming it."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no checkpoint (is this a run directory?)")
    try:
        return torch.load(path, weights_only=True)
    except Exception as exc:  # torch raises several types for a truncated or foreign file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ValueError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {first})") from exc


def json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple | set):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {obj!r}")


def write_json(path: Path, obj: Any) -> None:
    data = (json.dumps(obj, indent=2, default=json_default) + "\n").encode()
    atomic_write_bytes(path, lambda f: f.write(data))
