"""``mujoco``, imported with an OpenGL backend for offscreen rendering chosen first.

MuJoCo reads ``MUJOCO_GL`` once, when it is imported, and defaults to GLFW, which needs a display.
The Multi-Ant modules take ``mujoco`` from here (``from madrl_fast.envs.mujoco_gl import mujoco``),
which sets ``MUJOCO_GL`` where the user has not: ``egl`` when libEGL is installed, else ``osmesa``
when libOSMesa is, so that rendering works on a headless machine.  A ``MUJOCO_GL`` already set,
or a ``mujoco`` imported before, always wins.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

INSTALL_HINT = (
    "install an OpenGL backend for MuJoCo's offscreen renderer, e.g. on Debian/Ubuntu "
    "`apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri` (EGL, used with MUJOCO_GL=egl) or "
    "`apt-get install libosmesa6` (software OSMesa, MUJOCO_GL=osmesa), and set MUJOCO_GL before "
    "mujoco is first imported"
)


def choose_backend() -> str | None:
    """Sets and returns ``MUJOCO_GL`` (unchanged when set, or when mujoco is already imported)."""
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules or not sys.platform.startswith("linux"):
        return os.environ.get("MUJOCO_GL")
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


choose_backend()

import mujoco  # noqa: E402  (after MUJOCO_GL is set)

try:  # many simulations of one model on a thread pool: mujoco.batch in 4.0, mujoco.Batch later
    from mujoco.batch import Batch
except ImportError:  # pragma: no cover - depends on the installed release
    Batch = mujoco.Batch

__all__ = ["INSTALL_HINT", "Batch", "choose_backend", "mujoco"]
