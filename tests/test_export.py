"""``gcmpc export --onnx``: the ONNX graph computes what NumpyValue computes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from gcmpc.cli import main
from gcmpc.commands.export import checkpoint_c_max
from gcmpc.value import load_checkpoint, read_checkpoint

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from gcmpc.value.onnx import export_onnx, read_metadata, sidecar_path  # noqa: E402

CHECKPOINTS = Path(__file__).resolve().parents[1] / "src/gcmpc/diablo/checkpoints"
N = 1000
#: float64 graph vs NumpyValue: absolute, in cost units (V is O(10..1000) here)
ATOL_F64 = 1e-6
#: float32 graph vs NumpyValue: relative to the value scale max |V| of the batch
RTOL_F32 = 1e-5


def _inputs(path: Path, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """N observations ~ normal(in_mean, in_std) of the checkpoint (the statistics
    of the observations it was trained on) and goals uniform in its goal ranges."""
    arrays, meta = read_checkpoint(path)
    od = meta["obs_dim"]
    rng = np.random.default_rng(seed)
    obs = rng.normal(arrays["in_mean"][:od], arrays["in_std"][:od], size=(N, od))
    lo, hi = np.array(meta["goal_ranges"], dtype=float).T
    goal = rng.uniform(lo, hi, size=(N, lo.size))
    return obs, goal


def _run(onnx_path: Path, obs: np.ndarray, goal: np.ndarray, dtype) -> np.ndarray:
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    (v,) = sess.run(["value"], {"obs": obs.astype(dtype), "goal": goal.astype(dtype)})
    return v


@pytest.mark.parametrize("name", ["flat", "slope_dr"])
def test_onnx_equals_numpy_value(name, tmp_path):
    ck = CHECKPOINTS / f"{name}.npz"
    nv, meta = load_checkpoint(ck, numpy=True)
    obs, goal = _inputs(ck)
    ref = nv(obs, goal)
    scale = float(np.max(np.abs(ref)))

    c_max = checkpoint_c_max(meta)
    info64 = export_onnx(ck, tmp_path / "v64.onnx", dtype="float64", c_max=c_max)
    v64 = _run(tmp_path / "v64.onnx", obs, goal, np.float64)
    assert v64.shape == (N,) and v64.dtype == np.float64
    err64 = float(np.max(np.abs(v64 - ref)))
    assert err64 <= ATOL_F64, err64

    info32 = export_onnx(ck, tmp_path / "v32.onnx", c_max=c_max)
    v32 = _run(tmp_path / "v32.onnx", obs, goal, np.float32)
    assert v32.shape == (N,) and v32.dtype == np.float32
    err32 = float(np.max(np.abs(v32.astype(np.float64) - ref)))
    assert err32 <= RTOL_F32 * scale, (err32, scale)
    print(
        f"{name}: max |onnx - numpy| float64 {err64:.3g}, float32 {err32:.3g} "
        f"(value scale {scale:.4g})"
    )

    # dynamic batch: one row and a different N give the same values
    np.testing.assert_allclose(
        _run(tmp_path / "v64.onnx", obs[:1], goal[:1], np.float64),
        ref[:1],
        rtol=0,
        atol=ATOL_F64,
    )
    np.testing.assert_allclose(
        _run(tmp_path / "v64.onnx", obs[:7], goal[:7], np.float64),
        ref[:7],
        rtol=0,
        atol=ATOL_F64,
    )

    # graph interface
    model = onnx.load(str(tmp_path / "v32.onnx"))
    ins = {i.name: i.type.tensor_type for i in model.graph.input}
    assert list(ins) == ["obs", "goal"]
    obs_dim = len(meta["obs_layout"])  # 20 with the world yaw, 19 without
    assert [d.dim_param or d.dim_value for d in ins["obs"].shape.dim] == ["N", obs_dim]
    assert [d.dim_value for d in ins["goal"].shape.dim][1] == meta["goal_dim"]
    assert ins["obs"].elem_type == onnx.TensorProto.FLOAT
    assert [o.name for o in model.graph.output] == ["value"]
    ops = [n.op_type for n in model.graph.node]
    assert ops[:3] == ["Concat", "Sub", "Div"]  # normalisation inside the graph
    assert ops.count("Gemm") == len(meta["hidden"]) + 1

    # metadata: metadata_props == the sidecar == the checkpoint's fields
    for info, dt in ((info32, "float32"), (info64, "float64")):
        md = read_metadata(info["onnx"])
        side = json.loads(sidecar_path(info["onnx"]).read_text())
        assert md == side["metadata"] == info["metadata"]
        assert md["dtype"] == dt
        for key in (
            "robot",
            "task",
            "obs_layout",
            "goal_layout",
            "goal_ranges",
            "horizon",
            "gamma",
            "model_dt",
            "control_period",
            "obs_dim",
            "goal_dim",
        ):
            assert md[key] == meta[key], key
        # c_max of the Diablo cost = w_v + w_w + w_tip; clip as ValueMPC's
        cost = meta["train_config"]["controller"]["cost"]
        assert c_max == pytest.approx(cost["w_v"] + cost["w_w"] + cost["w_tip"])
        assert md["c_max"] == pytest.approx(c_max)
        assert md["value_clip"] == pytest.approx([0.0, c_max / (1 - meta["gamma"])])
        assert md["source_checkpoint"] == ck.name
        # the run settings and the training support travel with the model
        assert md.get("run_controller") == meta.get("run_controller")
        assert md.get("obs_support") == meta.get("obs_support")
        if name == "flat":
            assert md["run_controller"]["support_z"] == 4.0
            assert len(md["obs_support"]["mean"]) == obs_dim
        assert side["inputs"] == {
            "obs": ["N", obs_dim],
            "goal": ["N", meta["goal_dim"]],
        }
        assert side["outputs"] == {"value": ["N"]}


def test_cli_export(tmp_path, capsys, make_value):
    ck = CHECKPOINTS / "slope_dr.npz"
    out = tmp_path / "sub" / "slope.onnx"
    assert main(["export", str(ck), "--onnx", str(out)]) == 0
    text = capsys.readouterr().out
    assert str(out) in text and str(out.with_suffix(".json")) in text
    assert out.is_file() and out.with_suffix(".json").is_file()
    assert read_metadata(out)["dtype"] == "float32"

    assert main(["export", str(ck), "--onnx", str(out), "--float64", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["onnx"] == str(out) and res["metadata"]["dtype"] == "float64"
    assert res["metadata"]["goal_layout"] == ["v", "w", "alpha_deg"]
    assert res["metadata"]["value_clip"] == pytest.approx([0.0, 1800.0])
    # the library alone knows no task's cost: c_max and the clip range come from
    # the checkpoint's own c_max (training records it), and only from there
    _, meta = read_checkpoint(ck)
    bare = export_onnx(ck, tmp_path / "bare.onnx")["metadata"]
    assert bare["c_max"] == meta["c_max"] == pytest.approx(18.0)
    assert bare["value_clip"] == pytest.approx([0.0, 1800.0])
    assert bare["horizon"] == 46 and bare["gamma"] == 0.99 and bare["task"] == "slope"
    unknown = make_value(tmp_path / "old.npz", "slope", 46)  # no c_max recorded
    old = export_onnx(unknown, tmp_path / "old.onnx")["metadata"]
    assert "c_max" not in old and "value_clip" not in old
    obs, goal = _inputs(ck, seed=1)
    nv, _ = load_checkpoint(ck, numpy=True)
    np.testing.assert_allclose(
        _run(out, obs, goal, np.float64), nv(obs, goal), rtol=0, atol=ATOL_F64
    )


def test_cli_export_errors(tmp_path, capsys, monkeypatch):
    missing = tmp_path / "nope.npz"
    assert main(["export", str(missing), "--onnx", str(tmp_path / "a.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bogus = tmp_path / "bogus.npz"
    np.savez(bogus, x=np.zeros(3))
    assert main(["export", str(bogus), "--onnx", str(tmp_path / "a.onnx")]) == 2
    assert "not a gcmpc value checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "a.onnx").exists()
    # without the onnx package: a clear error naming the extra
    monkeypatch.setitem(sys.modules, "onnx", None)
    ck = CHECKPOINTS / "flat.npz"
    assert main(["export", str(ck), "--onnx", str(tmp_path / "a.onnx")]) == 2
    assert 'pip install "gcmpc[onnx]"' in capsys.readouterr().err
