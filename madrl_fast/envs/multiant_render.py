"""Multi-Ant frames through MuJoCo's offscreen renderer (spec 4.4: camera at half the extent)."""

from __future__ import annotations

import os

import numpy as np

from madrl_fast.envs.mujoco_gl import INSTALL_HINT, mujoco

HEIGHT, WIDTH = 480, 640  # the model's offscreen buffer is this size


class AntRenderer:
    """One lazily created ``mujoco.Renderer`` per env; :meth:`frame` draws one simulation."""

    def __init__(self, model: mujoco.MjModel, torso_body: int) -> None:
        self.model = model
        self.torso_body = torso_body
        self._renderer: mujoco.Renderer | None = None
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.distance = 0.5 * model.stat.extent
        self._camera.elevation = -25.0
        self._camera.azimuth = 90.0

    def _open(self) -> mujoco.Renderer:
        if self._renderer is None:
            backend = os.environ.get("MUJOCO_GL", "glfw (MuJoCo's default)")
            try:
                self._renderer = mujoco.Renderer(self.model, HEIGHT, WIDTH)
            except Exception as exc:  # FatalError, ImportError, ctypes errors: all "no GL here"
                raise RuntimeError(
                    f"MuJoCo's offscreen renderer could not start with MUJOCO_GL={backend} "
                    f"({type(exc).__name__}: {exc}); {INSTALL_HINT}"
                ) from exc
        return self._renderer

    def frame(self, data: mujoco.MjData) -> np.ndarray:
        """An (H, W, 3) uint8 frame of ``data``, the camera following the torso."""
        renderer = self._open()
        mujoco.mj_forward(self.model, data)
        self._camera.lookat[:] = data.xpos[self.torso_body]
        renderer.update_scene(data, camera=self._camera)
        return renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
