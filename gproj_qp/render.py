"""Offscreen rendering of the MuJoCo plant: still images and videos.

Headless Linux machines render with EGL (``MUJOCO_GL=egl``, set by ``import gproj_qp``
when no display is present). Task targets can be drawn as markers.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .errors import GprojError, InputError

__all__ = ["Renderer", "render_image"]

logger = logging.getLogger(__name__)


class Renderer:
    """An offscreen renderer of a MuJoCo model.

    Args:
        model: the MuJoCo model (e.g. ``robot.mj_model``).
        width, height: image size [pixel] (the model's offscreen buffer is enlarged to it).
        camera: a camera name of the model (default ``"overview"`` if present).
    """

    def __init__(self, model: mujoco.MjModel, width: int = 960, height: int = 720, camera: str | None = None) -> None:
        self.model = model
        for v, name in ((width, "width"), (height, "height")):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 16 <= v <= 8192:
                raise InputError(f"image {name} must be an integer number of pixels in [16, 8192], got {v!r}")
        # the offscreen buffer is a rendering setting of the model: grow it to the image
        vis = model.vis.global_
        vis.offwidth = max(int(vis.offwidth), int(width))
        vis.offheight = max(int(vis.offheight), int(height))
        try:
            self._r = mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # OpenGL not available
            raise GprojError(
                f"cannot create an offscreen OpenGL context ({exc}); on a headless machine set "
                "MUJOCO_GL=egl (or osmesa) before importing gproj_qp"
            ) from exc
        names = [model.camera(i).name for i in range(model.ncam)]
        if camera is None:
            camera = "overview" if "overview" in names else None
        elif camera not in names:
            raise InputError(f"unknown camera {camera!r}; the model has {names}")
        self.camera = camera

    def render(
        self, data: mujoco.MjData, markers: Iterable[tuple[Sequence[float], Sequence[float]]] = ()
    ) -> np.ndarray:
        """An RGB image (``height x width x 3``, uint8) of ``data``; ``markers`` are
        ``(position [m], rgba)`` spheres drawn at task targets."""
        if self.camera is None:
            self._r.update_scene(data)
        else:
            self._r.update_scene(data, camera=self.camera)
        scene = self._r.scene
        for pos, rgba in markers:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom],
                int(mujoco.mjtGeom.mjGEOM_SPHERE),
                np.array([0.018, 0, 0]),
                np.asarray(pos, dtype=float),
                np.eye(3).ravel(),
                np.asarray(rgba, dtype=np.float32),
            )
            scene.ngeom += 1
        return self._r.render().copy()

    def robot_mask(self, data: mujoco.MjData) -> np.ndarray:
        """Which of the image's pixels show the robot (geometry of a body other than the
        world: not the floor), from MuJoCo's segmentation rendering."""
        self._r.enable_segmentation_rendering()
        try:
            if self.camera is None:
                self._r.update_scene(data)
            else:
                self._r.update_scene(data, camera=self.camera)
            seg = self._r.render()
        finally:
            self._r.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        geom = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & (ids >= 0)
        robot = np.zeros_like(geom)
        robot[geom] = self.model.geom_bodyid[ids[geom]] != 0
        return robot

    def close(self) -> None:
        self._r.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def render_image(
    robot: Any, path: str | Path, q: Any = None, *, width: int = 960, height: int = 720, camera: str | None = None
) -> Path:
    """Render the robot at configuration ``q`` [rad] (default ``q0``) into a PNG file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = robot.mj_model
    d = mujoco.MjData(m)
    q = robot.q0 if q is None else np.asarray(q, dtype=float)
    d.qpos[:] = robot.plant_state(q, np.zeros(robot.nv))[0]  # MuJoCo's conventions (a floating base)
    mujoco.mj_forward(m, d)
    with Renderer(m, width, height, camera) as r:
        img = r.render(d)
        robot = r.robot_mask(d)
        view = f"camera {r.camera!r}" if r.camera else "the free camera"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(path, img)
    share = float(robot.mean())
    if share < 0.001:
        logger.warning(
            "%s shows no robot (%.2g %% of its pixels): nothing of it is in view of %s, or it has no "
            "visual geometry (gproj-qp check-robot's notes say what was dropped)",
            path, 100 * share, view,
        )  # fmt: skip
    else:
        level = float(np.percentile(img.max(axis=2), 99))  # 0-255: the brightest 1 % of the image
        if level < 48.0:
            logger.warning(
                "%s is all but black (its brightest pixels at %.0f of 255): no light reaches the scene seen "
                "from %s (an MJCF without <light> and with its headlight off?)",
                path, level, view,
            )  # fmt: skip
    return path
