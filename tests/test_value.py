"""Tests for gcmpc.value: fast forward vs torch, checkpoints, buffer, trainer."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import gcmpc
import gcmpc.value
from gcmpc.value import (
    NumpyValue,
    ReplayBuffer,
    ValueNet,
    ValueTrainConfig,
    ValueTrainer,
    checkpoint_metadata,
    load_checkpoint,
    load_training_state,
    save_checkpoint,
    save_training_state,
)

OBS_DIM = 20
OBS_LAYOUT = [f"o{i}" for i in range(OBS_DIM)]
FLAT_GOAL = ["v", "w"]
SLOPE_GOAL = ["v", "w", "alpha_deg"]
FLAT_RANGES = [[0.0, 1.0], [-1.2, 1.2]]
SLOPE_RANGES = [*FLAT_RANGES, [-25.0, 25.0]]

# NumpyValue (float64, normalisation folded into the weights) vs torch float32.
FORWARD_RTOL = 1e-5
FORWARD_ATOL = 1e-5
# ... vs torch float64 on the same weights: only the folding's rounding differs.
FORWARD64_RTOL = 1e-9

SHIPPED = Path(gcmpc.__file__).parent / "diablo" / "checkpoints"


def realistic_net(goal_dim: int = 2, seed: int = 0) -> ValueNet:
    """A net with random weights and non-trivial input and output normalisation."""
    net = ValueNet(OBS_DIM, goal_dim, seed=seed)
    rng = np.random.default_rng(seed + 100)
    D = OBS_DIM + goal_dim
    net.set_normalization(rng.normal(0, 0.5, D), rng.uniform(0.05, 2.0, D))
    net.set_output_normalization(400.0, 250.0)
    return net.eval()


def realistic_inputs(K: int, goal_dim: int = 2, seed: int = 1):
    rng = np.random.default_rng(seed)
    obs = rng.normal(0.0, 1.0, (K, OBS_DIM)) * rng.uniform(0.05, 2.0, OBS_DIM)
    lo = np.array(SLOPE_RANGES)[:goal_dim, 0]
    hi = np.array(SLOPE_RANGES)[:goal_dim, 1]
    goal = rng.uniform(lo, hi, (K, goal_dim))
    return obs, goal


def torch_value(net: ValueNet, obs, goal) -> np.ndarray:
    with torch.no_grad():
        return net(
            torch.from_numpy(obs).float(), torch.from_numpy(goal).float()
        ).numpy()


def meta(task: str = "flat", robot: str = "diablo") -> dict:
    goal = FLAT_GOAL if task == "flat" else SLOPE_GOAL
    ranges = FLAT_RANGES if task == "flat" else SLOPE_RANGES
    return checkpoint_metadata(
        robot=robot,
        task=task,
        obs_layout=OBS_LAYOUT,
        goal_layout=goal,
        goal_ranges=ranges,
        horizon=40,
        model_dt=0.005,
        control_period=0.01,
        gamma=0.99,
        train_config=ValueTrainConfig(),
    )


# ------------------------------------------------------------------ forward


@pytest.mark.parametrize("goal_dim", [2, 3])
def test_numpy_forward_matches_torch(goal_dim):
    net = realistic_net(goal_dim)
    obs, goal = realistic_inputs(30, goal_dim)
    fast = NumpyValue(net, max_batch=35)
    ref = torch_value(net, obs, goal)
    got = fast(obs, goal)
    assert got.shape == (30,)
    assert np.abs(ref).max() > 10.0  # cost-scale outputs, not a trivial check
    np.testing.assert_allclose(got, ref, rtol=FORWARD_RTOL, atol=FORWARD_ATOL)
    # one sample, and one goal shared by every row
    np.testing.assert_allclose(
        fast(obs[:1], goal[0]), ref[:1], rtol=FORWARD_RTOL, atol=FORWARD_ATOL
    )
    shared = torch_value(net, obs, np.repeat(goal[:1], 30, axis=0))
    np.testing.assert_allclose(
        fast(obs, goal[0]), shared, rtol=FORWARD_RTOL, atol=FORWARD_ATOL
    )


def test_numpy_forward_buffers_out_and_growth():
    net = realistic_net()
    obs, goal = realistic_inputs(50)
    fast = NumpyValue(net, max_batch=8)
    first = fast(obs[:8], goal[:8])
    out = np.empty(8)
    res = fast(obs[8:16], goal[8:16], out=out)
    assert res is out
    np.testing.assert_array_equal(first, fast(obs[:8], goal[:8]))  # not overwritten
    big = fast(obs, goal)  # grows once
    assert fast.max_batch == 50
    np.testing.assert_allclose(big, torch_value(net, obs, goal), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("goal_dim", [2, 3])
def test_from_arrays_matches_the_float64_torch_forward(goal_dim):
    net = realistic_net(goal_dim)
    fast = NumpyValue.from_arrays(net.to_arrays(), max_batch=30)
    assert (fast.obs_dim, fast.goal_dim, fast.hidden) == (OBS_DIM, goal_dim, (100, 100))
    obs, goal = realistic_inputs(30, goal_dim)
    net64 = copy.deepcopy(net).double()  # the same float32 weights, float64 maths
    with torch.no_grad():
        ref = net64(torch.from_numpy(obs), torch.from_numpy(goal)).numpy()
    got = fast(obs, goal)
    np.testing.assert_allclose(
        got, ref, rtol=FORWARD64_RTOL, atol=FORWARD64_RTOL * np.abs(ref).max()
    )
    # built from the arrays or from the net: the same numbers, bit for bit
    np.testing.assert_array_equal(got, NumpyValue(net)(obs, goal))


def test_numpy_value_update_from_net_or_arrays():
    a, b = realistic_net(seed=0), realistic_net(seed=1)
    obs, goal = realistic_inputs(10)
    fast = NumpyValue.from_arrays(a.to_arrays(), max_batch=10)
    fast.update_from(b)
    np.testing.assert_array_equal(fast(obs, goal), NumpyValue(b)(obs, goal))
    fast.update_from(a.to_arrays())
    np.testing.assert_array_equal(fast(obs, goal), NumpyValue(a)(obs, goal))
    with pytest.raises(ValueError, match="same shape"):
        fast.update_from(realistic_net(goal_dim=3))
    with pytest.raises(TypeError, match="needs a ValueNet or its arrays"):
        NumpyValue(object())


def test_from_arrays_refuses_broken_arrays_by_name():
    good = realistic_net().to_arrays()
    broken = {k: v for k, v in good.items() if k != "in_std"}
    with pytest.raises(ValueError, match="lack 'in_std'"):
        NumpyValue.from_arrays(broken)
    broken = {**good, "layer1.bias": np.zeros(7, dtype=np.float32)}
    with pytest.raises(ValueError, match="layer 1 has inconsistent shapes"):
        NumpyValue.from_arrays(broken)
    with pytest.raises(ValueError, match="layer 1 has inconsistent shapes"):
        ValueNet.from_arrays(broken)  # one parser for both
    broken = {**good, "layer0.weight": good["layer0.weight"].astype(str)}
    with pytest.raises(ValueError, match="layer0.weight has dtype"):
        NumpyValue.from_arrays(broken)
    with pytest.raises(ValueError, match="goal_dim is 22"):
        NumpyValue.from_arrays({**good, "goal_dim": np.array(22)})
    with pytest.raises(ValueError, match="fewer than two"):
        NumpyValue.from_arrays({})


def test_torch_goal_broadcast_and_shape_errors():
    net = realistic_net()
    obs, goal = realistic_inputs(4)
    a = net(torch.from_numpy(obs).float(), torch.from_numpy(goal[0]).float())
    b = net(
        torch.from_numpy(obs).float(),
        torch.from_numpy(np.repeat(goal[:1], 4, axis=0)).float(),
    )
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="goal must be"):
        net(torch.zeros(4, OBS_DIM), torch.zeros(3))
    with pytest.raises(ValueError, match="obs must be"):
        NumpyValue(net)(np.zeros((4, 19)), np.zeros(2))


def test_seeded_init_is_reproducible_and_leaves_global_rng():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a, b = ValueNet(seed=5), ValueNet(seed=5)
    assert torch.equal(torch.get_rng_state(), before)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert not torch.equal(a.linears[0].weight, ValueNet(seed=6).linears[0].weight)


def test_preserving_normalisation_changes_keep_the_function():
    net = realistic_net()
    obs, goal = realistic_inputs(30)
    ref = torch_value(net, obs, goal)
    rng = np.random.default_rng(3)
    D = net.input_dim
    net.set_normalization(
        rng.normal(0, 1, D), rng.uniform(0.1, 3.0, D), preserve_outputs=True
    )
    net.set_goal_range([0.0, -1.2], [1.0, 1.2], preserve_outputs=True)
    net.set_output_normalization(900.0, 31.0, preserve_outputs=True)
    np.testing.assert_allclose(torch_value(net, obs, goal), ref, rtol=1e-4, atol=1e-3)
    assert float(net.out_std) == 31.0
    np.testing.assert_allclose(
        net.in_std[OBS_DIM:].numpy(), np.array([1.0, 2.4]) / np.sqrt(12), rtol=1e-6
    )


def test_normalisation_std_is_floored():
    net = ValueNet()
    net.set_normalization(np.zeros(22), np.zeros(22))
    assert float(net.in_std.min()) == pytest.approx(1e-3)
    net.set_output_normalization(0.0, 0.0, std_floor=1.0)
    assert float(net.out_std) == 1.0


# -------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip_is_exact(tmp_path):
    net = realistic_net(3)
    obs, goal = realistic_inputs(30, 3)
    path = save_checkpoint(tmp_path / "v.npz", net, meta("slope"))
    loaded, m = load_checkpoint(path, expect={"robot": "diablo", "task": "slope"})
    assert isinstance(loaded, ValueNet)
    np.testing.assert_array_equal(
        torch_value(loaded, obs, goal), torch_value(net, obs, goal)
    )
    for k, v in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    assert m["goal_layout"] == SLOPE_GOAL
    assert m["obs_layout"] == OBS_LAYOUT
    assert m["goal_ranges"] == SLOPE_RANGES
    assert m["package_version"] == gcmpc.__version__
    assert (m["obs_dim"], m["goal_dim"], m["hidden"]) == (20, 3, [100, 100])
    assert m["train_config"]["minibatches"] == 64
    assert {"horizon", "model_dt", "control_period", "gamma", "format_version"} <= set(
        m
    )
    fast, _ = load_checkpoint(path, numpy=True, max_batch=30)
    assert isinstance(fast, NumpyValue)
    np.testing.assert_array_equal(fast(obs, goal), NumpyValue(net)(obs, goal))
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write left no temp file


def rewrite_checkpoint(src: Path, dst: Path, edit) -> Path:
    """Copy checkpoint ``src`` to ``dst`` after ``edit(arrays, metadata)``, which
    changes them in place or returns the metadata to store instead."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    m = json.loads(str(arrays["metadata_json"]))
    new = edit(arrays, m)
    arrays["metadata_json"] = np.array(json.dumps(m if new is None else new))
    np.savez(dst, **arrays)
    return dst


@pytest.mark.parametrize("numpy", [False, True])
def test_checkpoint_with_an_object_array_is_refused(tmp_path, numpy):
    good = save_checkpoint(tmp_path / "good.npz", realistic_net(), meta())

    def add_object(arrays, m):
        arrays["extra"] = np.array([{"pickled": "object"}], dtype=object)

    bad = rewrite_checkpoint(good, tmp_path / "pickled.npz", add_object)
    with pytest.raises(ValueError, match="pickled.npz is corrupt or not a gcmpc") as e:
        load_checkpoint(bad, numpy=numpy)
    assert "allow_pickle=False" in str(e.value)


def _drop_task(arrays, m):
    del m["task"]


def _short_obs_layout(arrays, m):
    m["obs_layout"] = m["obs_layout"][:-1]


def _wrong_goal_dim(arrays, m):
    m["goal_dim"] = 3


def _goal_layout_not_a_list(arrays, m):
    m["goal_layout"] = "v, w"


def _text_weights(arrays, m):
    arrays["layer1.weight"] = arrays["layer1.weight"].astype(str)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_drop_task, r"corrupt \(metadata lacks \['task'\]\)"),
        (_short_obs_layout, "obs_layout .* has 19 names but the net's obs_dim is 20"),
        (_wrong_goal_dim, "metadata dims do not match the stored weights"),
        (_goal_layout_not_a_list, "goal_layout is 'v, w', not a list of names"),
        (_text_weights, "layer1.weight has dtype <U"),
    ],
)
@pytest.mark.parametrize("numpy", [False, True])
def test_checkpoint_with_tampered_contents_is_refused(tmp_path, edit, message, numpy):
    good = save_checkpoint(tmp_path / "good.npz", realistic_net(), meta())
    bad = rewrite_checkpoint(good, tmp_path / "tampered.npz", edit)
    with pytest.raises(ValueError, match=message) as e:
        load_checkpoint(bad, numpy=numpy)
    assert "tampered.npz is corrupt" in str(e.value)
    assert "save_checkpoint" in str(e.value)  # says how to make a good one


def test_mismatched_task_is_refused_with_a_sentence(tmp_path):
    path = save_checkpoint(tmp_path / "slope.npz", realistic_net(3), meta("slope"))
    with pytest.raises(ValueError) as info:
        load_checkpoint(path, expect={"task": "flat", "goal_layout": FLAT_GOAL})
    msg = str(info.value)
    assert "trained for task 'slope' (goal [v, w, alpha_deg])" in msg
    assert "this run's task is 'flat' (goal [v, w])" in msg
    assert "--task slope" in msg and str(path) in msg


def test_mismatched_goal_dim_robot_obs_dim_are_refused(tmp_path):
    path = save_checkpoint(tmp_path / "flat.npz", realistic_net(2), meta("flat"))
    with pytest.raises(ValueError, match=r"goal \[v, w\]"):
        load_checkpoint(path, expect={"goal_dim": 3})
    with pytest.raises(ValueError, match="robot='diablo' but this run expects 'other'"):
        load_checkpoint(path, expect={"robot": "other"})
    with pytest.raises(ValueError, match="obs_dim=20 but this run expects 24"):
        load_checkpoint(path, expect={"obs_dim": 24})
    # the matching expectations pass, lists vs tuples alike
    load_checkpoint(
        path,
        expect={
            "robot": "diablo",
            "task": "flat",
            "goal_layout": ("v", "w"),
            "obs_dim": 20,
        },
    )


def test_save_refuses_metadata_that_does_not_fit_the_net(tmp_path):
    with pytest.raises(ValueError, match="goal_dim is 2"):
        save_checkpoint(tmp_path / "x.npz", realistic_net(2), meta("slope"))
    with pytest.raises(ValueError, match="lacks"):
        save_checkpoint(tmp_path / "x.npz", realistic_net(2), {"robot": "diablo"})


def test_missing_and_corrupt_checkpoints(tmp_path):
    missing = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_checkpoint(missing)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a checkpoint at all")
    with pytest.raises(ValueError, match="garbage.npz is corrupt") as e:
        load_checkpoint(garbage)
    # what it is, not NumPy's advice to unpickle it
    assert "not an .npz archive" in str(e.value) and "pickle" not in str(e.value)
    good = save_checkpoint(tmp_path / "good.npz", realistic_net(), meta())
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated.npz is corrupt"):
        load_checkpoint(truncated)
    with np.load(good, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    m = json.loads(str(arrays["metadata_json"]))
    m["format_version"] = 99
    arrays["metadata_json"] = np.array(json.dumps(m))
    future = tmp_path / "future.npz"
    np.savez(future, **arrays)
    with pytest.raises(ValueError, match="future.npz has format version 99"):
        load_checkpoint(future)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match="other.npz is corrupt or not a gcmpc"):
        load_checkpoint(other)
    listed = rewrite_checkpoint(good, tmp_path / "listed.npz", lambda a, m: [m])
    with pytest.raises(ValueError, match="metadata is not a JSON object"):
        load_checkpoint(listed, numpy=True)


def test_numpy_inference_does_not_import_torch():
    """The control loop's path, in a fresh interpreter: no torch anywhere."""
    code = textwrap.dedent(
        f"""
        import json, sys
        import numpy as np
        import gcmpc.value
        from gcmpc.value import NumpyValue, ValueTrainConfig, load_checkpoint

        value, meta = load_checkpoint(
            {str(SHIPPED / "flat.npz")!r}, numpy=True, expect={{"task": "flat"}}
        )
        obs = np.zeros((4, value.obs_dim))
        out = np.empty(4)
        value(obs, np.array([0.5, 0.0]), out=out)
        again, _ = load_checkpoint({str(SHIPPED / "slope_dr.npz")!r}, numpy=True)
        lazy_listed = "ValueNet" in dir(gcmpc.value)
        print(json.dumps({{
            "values": out.tolist(),
            "slope": again(np.zeros((4, again.obs_dim)), np.zeros(3)).tolist(),
            "torch": sorted(m for m in sys.modules if m.split(".")[0] == "torch"),
            "lazy_listed": lazy_listed,
            "config": ValueTrainConfig().minibatches,
        }}))
        """
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False
    )
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["torch"] == []
    assert np.isfinite(got["values"]).all() and np.isfinite(got["slope"]).all()
    assert got["lazy_listed"] and got["config"] == 64
    # the same numbers as through the torch net
    net, _ = load_checkpoint(SHIPPED / "flat.npz")
    ref = NumpyValue(net)(np.zeros((4, net.obs_dim)), np.array([0.5, 0.0]))
    np.testing.assert_array_equal(got["values"], ref)


def test_package_exports_and_lazy_names():
    for name in gcmpc.value.__all__:
        assert getattr(gcmpc.value, name) is not None, name
    assert set(gcmpc.value.__all__) <= set(dir(gcmpc.value))
    assert gcmpc.value.ValueNet is ValueNet
    assert ValueNet.__module__ == "gcmpc.value.network"
    assert ValueTrainer.__module__ == "gcmpc.value.trainer"
    with pytest.raises(AttributeError, match="has no attribute 'NoSuchName'"):
        _ = gcmpc.value.NoSuchName


# ------------------------------------------------------------ replay buffer


def fill(buf: ReplayBuffer, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        buf.add(
            np.full(buf.obs_dim, float(i)),
            np.full(buf.goal_dim, -float(i)),
            np.full(buf.state_dim, 2.0 * i),
            target=10.0 * i,
        )


def test_replay_buffer_ring_semantics():
    buf = ReplayBuffer(5, obs_dim=3, goal_dim=2, state_dim=4)
    fill(buf, 3)
    assert (len(buf), buf.pos) == (3, 3)
    assert set(buf.sample(200, np.random.default_rng(0))) == {0, 1, 2}
    fill(buf, 4, start=3)  # entries 0..6 into 5 slots: 5, 6 overwrite 0, 1
    assert (len(buf), buf.pos) == (5, 2)
    np.testing.assert_array_equal(buf.obs[:, 0], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.target, [50, 60, 20, 30, 40])
    np.testing.assert_array_equal(buf.state[:, 0], [10, 12, 4, 6, 8])
    np.testing.assert_array_equal(buf.goal[:, 1], [-5, -6, -2, -3, -4])
    idx = buf.sample(1000, np.random.default_rng(1))
    assert idx.min() >= 0 and idx.max() <= 4
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3, 1, 1, 1).sample(1)
    with pytest.raises(ValueError, match="state must be"):
        buf.add(np.zeros(3), np.zeros(2), np.zeros(5))
    with pytest.raises(ValueError, match="non-finite"):
        buf.add(np.full(3, np.nan), np.zeros(2), np.zeros(4))


def test_replay_buffer_state_dict_round_trip(tmp_path):
    buf = ReplayBuffer(7, obs_dim=3, goal_dim=2, state_dim=4, seed=3)
    fill(buf, 9)
    buf.add(np.ones(3), np.ones(2), np.ones(4))  # no cheap target: NaN
    buf.sample(5)  # advance its generator
    save_training_state(tmp_path / "s.pt", {"buffer": buf.state_dict()})
    other = ReplayBuffer(7, obs_dim=3, goal_dim=2, state_dim=4, seed=99)
    other.load_state_dict(load_training_state(tmp_path / "s.pt")["buffer"])
    for name in ("obs", "goal", "state", "target"):
        np.testing.assert_array_equal(getattr(other, name), getattr(buf, name))
    assert (other.pos, other.size) == (buf.pos, buf.size)
    np.testing.assert_array_equal(other.sample(20), buf.sample(20))
    fill(other, 2)
    fill(buf, 2)
    np.testing.assert_array_equal(other.obs, buf.obs)
    with pytest.raises(ValueError, match="capacity 7"):
        ReplayBuffer(8, 3, 2, 4).load_state_dict(buf.state_dict())


# ------------------------------------------------------------------ trainer


def toy_target(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """A known smooth function of (o, g) on the cost scale (hundreds)."""
    return (
        300.0
        + 80.0 * np.sin(obs[:, 0]) * goal[:, 0]
        + 60.0 * obs[:, 1] ** 2
        - 90.0 * goal[:, 1] * obs[:, 2]
    )


def toy_buffer(n: int = 1000, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(3000, obs_dim=OBS_DIM, goal_dim=2, state_dim=5, seed=seed)
    obs = rng.normal(0.0, 1.0, (n, OBS_DIM))
    goal = rng.uniform([0.0, -1.2], [1.0, 1.2], (n, 2))
    targets = toy_target(obs, goal)
    for i in range(n):
        buf.add(obs[i], goal[i], np.zeros(5), target=targets[i])
    return buf


def make_trainer(seed: int = 0) -> ValueTrainer:
    net = ValueNet(OBS_DIM, 2, seed=seed)
    net.set_goal_range([0.0, -1.2], [1.0, 1.2])
    return ValueTrainer(net, ValueTrainConfig(), seed=seed)


def test_trainer_lowers_the_loss_on_a_toy_regression():
    buf = toy_buffer()
    trainer = make_trainer()
    losses = [trainer.update(buf) for _ in range(20)]
    assert trainer.obs_norm_fitted
    assert trainer.last_losses.shape == (64,)
    assert losses[-1] < 0.5 * losses[0], losses
    assert losses[-1] < 0.5 * losses[1], losses  # not only the first-update drop
    # the output scale follows the targets: the net learns unit-scale numbers
    assert float(trainer.net.out_mean) == pytest.approx(
        buf.target[:1000].mean(), rel=0.05
    )
    assert float(trainer.net.out_std) == pytest.approx(buf.target[:1000].std(), rel=0.1)


def test_trainer_faithful_targets_callback():
    buf = toy_buffer(300)
    trainer = make_trainer()
    seen = []

    def targets_fn(idx):
        seen.append(idx.copy())
        return toy_target(buf.obs[idx], buf.goal[idx])

    trainer.update(buf, targets_fn=targets_fn)
    assert len(seen) == 64 and all(s.shape == (32,) for s in seen)
    with pytest.raises(ValueError, match="shape"):
        trainer.update(buf, targets_fn=lambda idx: np.zeros(3))
    buf.add(np.zeros(OBS_DIM), np.zeros(2), np.zeros(5))  # no cheap target
    small = ReplayBuffer(3, OBS_DIM, 2, 5)
    small.add(np.zeros(OBS_DIM), np.zeros(2), np.zeros(5))
    with pytest.raises(ValueError, match="non-finite value targets"):
        trainer.update(small)


def autograd_update(trainer: ValueTrainer, buf: ReplayBuffer) -> float:
    """The update as torch writes it (autograd, ``torch.optim.Adam.step``, the
    net's own normalisation methods): the oracle of the NumPy update."""
    cfg, net = trainer.config, trainer.net
    trainer._maybe_fit_obs_norm(buf)
    losses = []
    for _ in range(cfg.minibatches):
        idx = buf.sample(cfg.batch_size, trainer.rng)
        t = buf.target[idx]
        trainer._merge_target_stats(t)
        net.set_output_normalization(
            trainer.target_mean,
            trainer.target_std,
            std_floor=cfg.min_target_std,
            preserve_outputs=True,
        )
        obs = torch.from_numpy(buf.obs[idx]).float()
        goal = torch.from_numpy(buf.goal[idx]).float()
        y = net.forward_normalized(obs, goal)
        y_target = net.normalize_targets(torch.from_numpy(t).float())
        loss = torch.mean((y - y_target) ** 2)
        trainer.optimizer.zero_grad()
        loss.backward()
        trainer.optimizer.step()
        losses.append(loss.item())
    trainer.updates += 1
    return float(np.mean(losses))


def test_trainer_update_is_autograd_and_torch_adam():
    # same minibatches (same sampler seed), 20 updates = 1280 Adam steps; the
    # second half switches the oracle's trainer to the NumPy update, so the
    # optimiser state it left (torch's format) is what the NumPy step continues
    buf = toy_buffer(1000)
    oracle, fast, mixed = make_trainer(3), make_trainer(3), make_trainer(3)
    lo, lf = [], []
    for k in range(20):
        lo.append(autograd_update(oracle, buf))
        lf.append(fast.update(buf))
        if k < 10:
            autograd_update(mixed, buf)
        else:
            mixed.update(buf)
    np.testing.assert_allclose(lf, lo, rtol=1e-4)
    for name, ref in oracle.net.state_dict().items():
        for other in (fast, mixed):
            got = other.net.state_dict()[name]
            scale = float(ref.abs().max()) or 1.0
            assert float((got - ref).abs().max()) <= 1e-4 * scale, name
    for st_o, st_f in zip(
        oracle.optimizer.state_dict()["state"].values(),
        fast.optimizer.state_dict()["state"].values(),
        strict=True,
    ):
        assert float(st_f["step"]) == float(st_o["step"]) == 20 * 64
        torch.testing.assert_close(
            st_f["exp_avg_sq"], st_o["exp_avg_sq"], rtol=1e-3, atol=1e-12
        )


def test_flushing_subnormal_moments_leaves_the_weights_bit_for_bit(monkeypatch):
    import gcmpc.value.trainer as vt

    buf = toy_buffer(500)
    runs = []
    for flush in (True, False):
        if not flush:
            monkeypatch.setattr(vt._AdamState, "flush_denormals", lambda self: None)
        tr = make_trainer(4)
        tr.update(buf)
        # subnormal moments, as dead units leave them after many steps
        for st in tr.optimizer.state.values():
            for key in ("exp_avg", "exp_avg_sq"):
                a = st[key].numpy()
                a.flat[::2] = np.float32(1e-40)
        tr.update(buf)
        tr.update(buf)
        runs.append(tr)
    for name, w in runs[0].net.state_dict().items():
        assert torch.equal(w, runs[1].net.state_dict()[name]), name
    v = [st["exp_avg_sq"].numpy() for st in runs[0].optimizer.state.values()]
    tiny = np.finfo(np.float32).tiny
    assert not any(((a != 0) & (np.abs(a) < tiny)).any() for a in v)


def test_trainer_is_deterministic():
    buf = toy_buffer(400)
    a, b = make_trainer(seed=1), make_trainer(seed=1)
    la = [a.update(buf) for _ in range(3)]
    lb = [b.update(buf) for _ in range(3)]
    assert la == lb


def test_resume_gives_identical_losses(tmp_path):
    buf_a = toy_buffer(200, seed=4)
    buf_b = toy_buffer(200, seed=4)
    extra = toy_buffer(300, seed=5)

    def step(trainer, buf, k):
        # Algorithm 1 shape: add a few states, then update
        for i in range(10 * k, 10 * k + 10):
            buf.add(extra.obs[i], extra.goal[i], extra.state[i], extra.target[i])
        return trainer.update(buf)

    a = make_trainer(seed=2)
    straight = [step(a, buf_a, k) for k in range(6)]

    b = make_trainer(seed=2)
    first = [step(b, buf_b, k) for k in range(3)]
    path = save_training_state(
        tmp_path / "train.pt", {"trainer": b.state_dict(), "buffer": buf_b.state_dict()}
    )
    del b, buf_b
    state = load_training_state(path)
    c = make_trainer(seed=77)  # different seed and init: all comes from the file
    buf_c = ReplayBuffer(3000, obs_dim=OBS_DIM, goal_dim=2, state_dim=5)
    c.load_state_dict(state["trainer"])
    buf_c.load_state_dict(state["buffer"])
    resumed = first + [step(c, buf_c, k) for k in range(3, 6)]
    assert resumed == straight  # bit for bit
    for k, v in a.net.state_dict().items():
        assert torch.equal(c.net.state_dict()[k], v), k


def test_training_state_missing_and_corrupt(tmp_path):
    with pytest.raises(FileNotFoundError, match="absent.pt"):
        load_training_state(tmp_path / "absent.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="bad.pt is corrupt"):
        load_training_state(bad)


def test_training_state_refuses_pickled_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "gcmpc-value-training-state", "x": Evil()}, path)
    with pytest.raises(ValueError, match="corrupt"):
        load_training_state(path)


def test_train_config_validation():
    with pytest.raises(ValueError, match="lr"):
        ValueTrainConfig(lr=0.0)
    with pytest.raises(ValueError, match="batch_size"):
        ValueTrainConfig(batch_size=0)
    with pytest.raises(ValueError, match="minibatches"):
        ValueTrainConfig(minibatches=0)
    cfg = ValueTrainConfig()
    assert (cfg.lr, cfg.batch_size, cfg.minibatches) == (1e-3, 32, 64)
