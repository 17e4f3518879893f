"""MP4 videos of the plant with a camera that follows the base, and the viewer's
framing.

Two kinds of video: :class:`VideoRecorder` renders the MuJoCo scene offscreen;
where no OpenGL context can be made, :class:`SketchVideo` draws the logged base
poses with matplotlib instead (a top view with the reference path and a side view),
so that every machine gets a video. :func:`frame_camera` and :class:`SceneMarks`
give the offscreen camera and MuJoCo's interactive viewer the same framing and the
same reference path.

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


#: How the camera frames the robot: 2.5 m behind and to the side, 20 deg down (the
#: Diablo, about 0.5 m tall, fills about a third of the frame's height).
FRAMING = {"distance": 2.5, "azimuth": 135.0, "elevation": -20.0}


def frame_camera(
    cam: mujoco.MjvCamera,
    model: mujoco.MjModel,
    *,
    body: str = "base",
    distance: float = FRAMING["distance"],
    azimuth: float = FRAMING["azimuth"],
    elevation: float = FRAMING["elevation"],
) -> mujoco.MjvCamera:
    """Make ``cam`` follow ``body`` at a fixed distance and angle (in place)."""
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = model.body(body).id
    cam.fixedcamid = -1
    cam.distance = float(distance)
    cam.azimuth = float(azimuth)
    cam.elevation = float(elevation)
    return cam


def tracking_camera(model: mujoco.MjModel, **framing: float) -> mujoco.MjvCamera:
    """A new camera that follows the base (see :func:`frame_camera`)."""
    return frame_camera(mujoco.MjvCamera(), model, **framing)


class SceneMarks:
    """The reference path (a polyline a few cm above the ground) and a marker at
    the current reference point, drawn into a ``mujoco.MjvScene``: the viewer's
    ``user_scn`` or an offscreen renderer's scene.

    Args:
        path: (N, 3) points of the reference path (world frame).
        max_segments: at most this many segments are drawn (the path is thinned).
    """

    PATH_RGBA = np.array([0.1, 0.45, 0.95, 0.9], dtype=np.float32)
    MARK_RGBA = np.array([0.95, 0.35, 0.1, 0.9], dtype=np.float32)

    def __init__(self, path: np.ndarray, *, max_segments: int = 200) -> None:
        path = np.asarray(path, dtype=float)
        if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2:
            raise ValueError(f"path must be (N >= 2, 3) points, got {path.shape}")
        step = max(1, int(np.ceil((len(path) - 1) / max_segments)))
        self.path = (
            path[::step]
            if (len(path) - 1) % step == 0
            else np.vstack([path[::step], path[-1:]])
        )

    def draw(self, scene: mujoco.MjvScene, marker: np.ndarray | None = None) -> int:
        """Append the path (and the marker) to ``scene``; returns the geoms added
        (fewer when the scene is full)."""
        start = scene.ngeom
        for a, b in zip(self.path[:-1], self.path[1:], strict=True):
            if not self._add(scene):
                break
            g = scene.geoms[scene.ngeom - 1]
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, 3.0, a, b)
        if marker is not None and self._add(scene):
            g = scene.geoms[scene.ngeom - 1]
            mujoco.mjv_initGeom(
                g,
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([0.04, 0.0, 0.0]),
                np.asarray(marker, dtype=float),
                np.eye(3).ravel(),
                self.MARK_RGBA,
            )
        return scene.ngeom - start

    def _add(self, scene: mujoco.MjvScene) -> bool:
        if scene.ngeom >= scene.maxgeom:
            return False
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            g,
            mujoco.mjtGeom.mjGEOM_LINE,
            np.zeros(3),
            np.zeros(3),
            np.eye(3).ravel(),
            self.PATH_RGBA,
        )
        scene.ngeom += 1
        return True


def encode_mp4(frames: list[np.ndarray], path: str | os.PathLike, fps: int) -> Path:
    """Encode RGB frames (H, W, 3 uint8) to an H.264 MP4, atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    with imageio.get_writer(
        tmp,
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        pixelformat="yuv420p",
        macro_block_size=16,
        ffmpeg_log_level="error",
    ) as w:
        for f in frames:
            w.append_data(f)
    os.replace(tmp, path)
    return path


class _OnSimClock:
    """Capture on the simulation clock: one frame every ``1 / fps`` s."""

    fps: int
    period: float
    _next_t: float

    def capture(self, data: mujoco.MjData) -> None:  # pragma: no cover
        raise NotImplementedError

    def maybe_capture(self, data: mujoco.MjData) -> None:
        """Take a frame if the next frame time has been reached on the sim clock."""
        if data.time + 1e-9 >= self._next_t:
            self.capture(data)
            self._next_t += self.period * max(
                1, int((data.time + 1e-9 - self._next_t) / self.period) + 1
            )


class VideoRecorder(_OnSimClock):
    """Render the plant offscreen every ``1 / fps`` s of simulated time into an MP4.

    Args:
        model: the plant model.
        path: output ``.mp4`` file.
        fps: frames per simulated second (and the video's frame rate).
        width, height: frame size in pixels (at most the model's offscreen buffer,
            640 x 480 by default).
        marks: the reference path to draw into every frame.

    Raises:
        RuntimeError: no OpenGL context can be created (e.g. OSMesa missing).
    """

    kind = "mujoco"

    def __init__(
        self,
        model: mujoco.MjModel,
        path: str | os.PathLike,
        *,
        fps: int = 30,
        width: int = 320,
        height: int = 240,
        marks: SceneMarks | None = None,
    ) -> None:
        if fps <= 0 or width <= 0 or height <= 0:
            raise ValueError("video fps, width and height must be > 0")
        self.marks = marks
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
        if self.marks is not None:
            self.marks.draw(self._renderer.scene)
        self._frames.append(self._renderer.render().copy())

    def write(self) -> Path | None:
        """Encode the frames taken so far to ``path`` (None if there are none)."""
        if not self._frames:
            return None
        return encode_mp4(self._frames, self.path, self.fps)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class SketchVideo(_OnSimClock):
    """A video without OpenGL: the base's logged pose drawn with matplotlib, a top
    view (the reference path, the trail, the base as an oriented box) beside a side
    view (height over the distance travelled, the base's pitch as a stick).

    Args:
        model: the plant model (for the body id).
        path: output ``.mp4`` file.
        fps: frames per simulated second (and the video's frame rate).
        width, height: frame size in pixels.
        body: the body whose pose is drawn.
        reference: (N, 2) or (N, 3) reference path (x, y[, z]) for the top view.
    """

    kind = "sketch"

    def __init__(
        self,
        model: mujoco.MjModel,
        path: str | os.PathLike,
        *,
        fps: int = 30,
        width: int = 640,
        height: int = 320,
        body: str = "base",
        reference: np.ndarray | None = None,
    ) -> None:
        if fps <= 0 or width <= 0 or height <= 0:
            raise ValueError("video fps, width and height must be > 0")
        self.path = Path(path)
        self.fps = int(fps)
        self.period = 1.0 / self.fps
        self.size = (int(width), int(height))
        self._body = model.body(body).id
        self.reference = None if reference is None else np.asarray(reference)[:, :2]
        self._poses: list[np.ndarray] = []  # t, x, y, z, yaw, pitch
        self._next_t = 0.0

    @property
    def frames(self) -> int:
        return len(self._poses)

    def capture(self, data: mujoco.MjData) -> None:
        """Log the body's pose now (drawn when the video is written)."""
        x, y, z = data.xpos[self._body]
        w, qx, qy, qz = data.xquat[self._body]
        yaw = np.arctan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        pitch = np.arcsin(np.clip(2 * (w * qy - qz * qx), -1.0, 1.0))
        self._poses.append(np.array([data.time, x, y, z, yaw, pitch]))

    def write(self) -> Path | None:
        """Draw every logged pose as a frame and encode them (None if none)."""
        if not self._poses:
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        P = np.array(self._poses)
        t, x, y, z, yaw, pitch = P.T
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        xy = (
            np.c_[x, y]
            if self.reference is None
            else np.r_[np.c_[x, y], self.reference]
        )
        lo, hi = xy.min(axis=0) - 0.5, xy.max(axis=0) + 0.5
        w_px, h_px = self.size
        dpi = 80
        fig, (top, side) = plt.subplots(
            1,
            2,
            figsize=(w_px / dpi, h_px / dpi),
            dpi=dpi,
            gridspec_kw={"width_ratios": [1, 1.4]},
        )
        top.set(
            xlim=(lo[0], hi[0]),
            ylim=(lo[1], hi[1]),
            aspect="equal",
            xlabel="x (m)",
            ylabel="y (m)",
            title="top view",
        )
        if self.reference is not None:
            top.plot(*self.reference.T, color="0.6", lw=1, ls="--")
        (trail,) = top.plot([], [], color="tab:blue", lw=1.5)
        (box,) = top.plot([], [], color="k", lw=2)
        side.set(
            xlim=(-0.2, s[-1] + 0.5),
            ylim=(0.0, max(0.8, z.max() + 0.3)),
            xlabel="distance travelled (m)",
            ylabel="height (m)",
            title="side view",
        )
        (stick,) = side.plot([], [], color="k", lw=3)
        (hist,) = side.plot([], [], color="tab:blue", lw=1)
        clock = side.text(0.02, 0.92, "", transform=side.transAxes)
        fig.tight_layout()
        frames = []
        half_l, half_w = 0.12, 0.25  # the base's footprint (m), for the box
        corners = np.array(
            [
                [half_l, half_w],
                [-half_l, half_w],
                [-half_l, -half_w],
                [half_l, -half_w],
                [half_l, half_w],
            ]
        )
        for i in range(len(P)):
            c, sn = np.cos(yaw[i]), np.sin(yaw[i])
            pts = corners @ np.array([[c, sn], [-sn, c]]) + [x[i], y[i]]
            trail.set_data(x[: i + 1], y[: i + 1])
            box.set_data(pts[:, 0], pts[:, 1])
            # the base as a 0.4 m stick from the axle height, leaning by its pitch
            stick.set_data(
                [s[i], s[i] + 0.4 * np.sin(pitch[i])],
                [z[i] - 0.2, z[i] - 0.2 + 0.4 * np.cos(pitch[i])],
            )
            hist.set_data(s[: i + 1], z[: i + 1])
            clock.set_text(f"t = {t[i]:.2f} s")
            fig.canvas.draw()
            frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        plt.close(fig)
        return encode_mp4(frames, self.path, self.fps)

    def close(self) -> None:
        self._poses.clear()
