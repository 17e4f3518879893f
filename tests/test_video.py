"""Videos on every machine: the matplotlib sketch, the fallback to it, the framing
and the reference path the viewer and the MuJoCo video share."""

import json

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

from gcmpc import video
from gcmpc.cli import main
from gcmpc.diablo.model import load_plant


def test_frame_camera_follows_the_base():
    from gcmpc.diablo.scenarios import task_terrain

    m = load_plant(task_terrain("flat"))
    cam = video.frame_camera(mujoco.MjvCamera(), m)
    assert cam.type == mujoco.mjtCamera.mjCAMERA_TRACKING
    assert cam.trackbodyid == m.body("base").id
    assert (cam.distance, cam.azimuth, cam.elevation) == (2.5, 135.0, -20.0)
    # the viewer's own free camera would sit 1.5 x the model's extent away: 15 m
    free = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(m, free)
    assert free.distance == pytest.approx(15.0) and free.distance > 5 * cam.distance


def test_scene_marks_draw_the_path_and_respect_the_scene_size():
    m = load_plant()
    path = np.c_[np.linspace(0, 3, 31), np.zeros(31), np.full(31, 0.02)]
    marks = video.SceneMarks(path)
    scene = mujoco.MjvScene(m, maxgeom=100)
    assert marks.draw(scene, marker=[1.0, 0.0, 0.05]) == 31  # 30 segments + marker
    seg = scene.geoms[0]
    assert seg.type == mujoco.mjtGeom.mjGEOM_LINE
    np.testing.assert_allclose(seg.pos, [0.0, 0.0, 0.02], atol=1e-6)  # from ...
    assert seg.size[2] == pytest.approx(0.1)  # ... 0.1 m along the path
    assert scene.geoms[30].type == mujoco.mjtGeom.mjGEOM_SPHERE
    small = mujoco.MjvScene(m, maxgeom=10)
    assert marks.draw(small) == 10 and small.ngeom == 10
    long = video.SceneMarks(np.c_[np.arange(1001.0), np.zeros((1001, 2))])
    assert len(long.path) - 1 <= 200
    np.testing.assert_array_equal(long.path[[0, -1]], [[0, 0, 0], [1000, 0, 0]])


def test_sketch_video_draws_one_frame_per_period(tmp_path):
    m = load_plant()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    ref = np.c_[np.linspace(0, 1, 20), np.zeros(20)]
    rec = video.SketchVideo(m, tmp_path / "s.mp4", fps=20, reference=ref)
    while d.time < 0.5 - 1e-9:
        rec.maybe_capture(d)
        mujoco.mj_step(m, d, nstep=10)
    assert rec.frames == 10  # 0.5 s at 20 frames per simulated second
    path = rec.write()
    frames = iio.imread(path)
    assert frames.shape == (10, 320, 640, 3)
    assert frames.std() > 1.0
    assert np.abs(frames[0].astype(int) - frames[-1]).sum() > 0  # the clock moves


def test_no_opengl_falls_back_to_the_sketch(tmp_path, monkeypatch, capsys):
    def no_gl(*args, **kwargs):
        raise RuntimeError("cannot create an OpenGL context")

    monkeypatch.setattr(video, "VideoRecorder", no_gl)
    out = tmp_path / "run"
    argv = ["track", "--duration", "0.3", "--horizon", "10", "--samples", "8"]
    rc = main([*argv, "--value", "none", "--json", "--out", str(out)])
    assert rc == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert "matplotlib sketch" in cap.err
    assert doc["files"]["video_kind"] == "sketch"
    frames = iio.imread(doc["files"]["video"])
    assert len(frames) == 10 and frames.shape[1:] == (240, 640, 3)
    # insisting on MuJoCo's rendering is an error, not a silent sketch
    rc = main([*argv, "--value", "none", "--video-kind", "mujoco", "--out", str(out)])
    assert rc != 0
    assert "--video-kind mujoco" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["auto", "mujoco", "sketch"])
def test_video_kind_is_a_config_choice(kind, tmp_path):
    from gcmpc.diablo.scenarios import TrackConfig

    assert TrackConfig(video_kind=kind).video_kind == kind
    with pytest.raises(ValueError, match="video_kind"):
        TrackConfig(video_kind="gif")
