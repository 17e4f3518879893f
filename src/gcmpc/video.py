"""Offscreen MP4 videos of the plant with a camera that follows the base.

Rendering uses ``mujoco.Renderer`` (OpenGL). Without a display, MuJoCo needs a
software context: this module sets ``MUJOCO_GL=osmesa`` when there is no
``DISPLAY`` and ``MUJOCO_GL`` is unset. MuJoCo reads ``MUJOCO_GL`` once, when it is
first imported; if that already happened with the default (GLFW) backend, the
recorder switches the renderer's context class to OSMesa itself. OSMesa needs the
system library ``libOSMesa`` (Debian/Ubuntu: ``apt-get install libosmesa6``).

Frames are taken on the simulation clock, one every ``1 / fps`` seconds of simulated
time, and encoded with imageio's ffmpeg writer (H.264, yuv420p).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "osmesa")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def _use_osmesa_if_headless() -> None:
    """Point the renderer at OSMesa when MuJoCo chose GLFW and there is no display."""
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY"):
        return
    from mujoco.rendering.classic import gl_context

    current = getattr(gl_context, "GLContext", None)
    if current is not None and "glfw" not in getattr(current, "__module__", ""):
        return
    try:
        from mujoco.osmesa import GLContext
    except ImportError as exc:
        raise RuntimeError(
            f"offscreen rendering needs OSMesa ({exc}); install libosmesa6 "
            "(apt-get install libosmesa6) or run with MUJOCO_GL=egl, or pass "
            "--no-video"
        ) from exc
    gl_context.GLContext = GLContext


def tracking_camera(
    model: mujoco.MjModel,
    *,
    body: str = "base",
    distance: float = 2.5,
    azimuth: float = 135.0,
    elevation: float = -20.0,
) -> mujoco.MjvCamera:
    """A camera that follows ``body`` at a fixed distance and angle."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = model.body(body).id
    cam.fixedcamid = -1
    cam.distance = float(distance)
    cam.azimuth = float(azimuth)
    cam.elevation = float(elevation)
    return cam


class VideoRecorder:
    """Render the plant offscreen every ``1 / fps`` s of simulated time into an MP4.

    Args:
        model: the plant model.
        path: output ``.mp4`` file.
        fps: frames per simulated second (and the video's frame rate).
        width, height: frame size in pixels (at most the model's offscreen buffer,
            640 x 480 by default).

    Raises:
        RuntimeError: no OpenGL context can be created (e.g. OSMesa missing).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        path: str | os.PathLike,
        *,
        fps: int = 30,
        width: int = 320,
        height: int = 240,
    ) -> None:
        if fps <= 0 or width <= 0 or height <= 0:
            raise ValueError("video fps, width and height must be > 0")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"video size {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        _use_osmesa_if_headless()
        self.model = model
        self.path = Path(path)
        self.fps = int(fps)
        self.period = 1.0 / self.fps
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # the GL backends raise assorted error types
            raise RuntimeError(
                f"cannot create an OpenGL context for offscreen rendering ({exc}); "
                "install libosmesa6 or set MUJOCO_GL=egl/osmesa, or pass --no-video"
            ) from exc
        self.camera = tracking_camera(model)
        self._frames: list[np.ndarray] = []
        self._next_t = 0.0

    @property
    def frames(self) -> int:
        return len(self._frames)

    def capture(self, data: mujoco.MjData) -> None:
        """Render one frame of ``data`` now."""
        self._renderer.update_scene(data, camera=self.camera)
        self._frames.append(self._renderer.render().copy())

    def maybe_capture(self, data: mujoco.MjData) -> None:
        """Render a frame if the next frame time has been reached on the sim clock."""
        if data.time + 1e-9 >= self._next_t:
            self.capture(data)
            self._next_t += self.period * max(
                1, int((data.time + 1e-9 - self._next_t) / self.period) + 1
            )

    def write(self) -> Path | None:
        """Encode the frames taken so far to ``path`` (None if there are none)."""
        if not self._frames:
            return None
        import imageio.v2 as imageio

        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix}")
        with imageio.get_writer(
            tmp,
            format="FFMPEG",
            mode="I",
            fps=self.fps,
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=16,
            ffmpeg_log_level="error",
        ) as w:
            for f in self._frames:
                w.append_data(f)
        os.replace(tmp, self.path)
        return self.path

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
