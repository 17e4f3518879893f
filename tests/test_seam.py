"""The Task seam: one checkpoint gives one controller everywhere, the generic value
MPC is the Diablo MPC, the terminal value's clip, and the package's layering."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

import gcmpc
from gcmpc.cli import build_parser
from gcmpc.commands.track import resolve
from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.cost import CostConfig, max_stage_cost
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.diablo.scenarios import build
from gcmpc.diablo.task import DEFAULT_TERMINAL_ALPHA, DiabloTask
from gcmpc.diablo.terrain import Slope
from gcmpc.diablo.values import load_value, shipped_value, spec_from_checkpoint
from gcmpc.mppi import RolloutBatch
from gcmpc.value_mpc import ValueMPC

#: the tracking task that runs each shipped value
TRACK_TASK = {"flat": "flat", "slope_dr": "slope"}


def _track(*argv: str):
    return resolve(build_parser().parse_args(["track", "--no-video", *argv]))


def _run_free(c: ControllerConfig) -> ControllerConfig:
    """The controller without the settings that belong to a run."""
    return replace(c, seed=0, nthread=None)


# ------------------------------------------ one checkpoint, one controller


@pytest.mark.parametrize("name", ["flat", "slope_dr"])
@pytest.mark.parametrize("overrides", [(), ("--horizon", "20", "--samples", "12")])
def test_track_and_evaluate_build_the_same_controller_from_one_checkpoint(
    name, overrides
):
    path = shipped_value(name)
    assert path is not None, f"the package ships {name}.npz"
    task = TRACK_TASK[name]
    cfg, trained = _track("--task", task, "--value", str(path), *overrides)
    kw = {}
    if overrides:
        kw = dict(horizon=int(overrides[1]), num_samples=int(overrides[3]))
    spec = spec_from_checkpoint(path, **kw)
    assert trained is not None and cfg.value == str(path)
    assert spec.value_path == str(path)
    assert _run_free(cfg.controller) == _run_free(spec.controller)
    # the checkpoint's training settings, not the controller defaults
    meta = trained.meta
    want_h = kw.get("horizon", meta["horizon"])
    assert cfg.controller.horizon == spec.controller.horizon == want_h
    assert cfg.controller.num_samples == kw.get("num_samples", 30)
    trained_dt = meta["train_config"]["controller"]["model_dt"]
    assert spec.controller.model_dt == trained_dt != ControllerConfig().model_dt
    # ... and the same task (cost, noise, terminal goal) around it
    track_task, _, _, _, mpc = build(cfg, trained)
    try:
        assert track_task == spec.task
        assert mpc.task == spec.task and mpc.value is not None
        assert mpc.mppi.config == spec.controller.mppi_config()
    finally:
        mpc.close()


def test_every_trained_setting_reaches_both_and_run_settings_do_not(
    tmp_path, make_value
):
    trained_ctrl = {
        "model_dt": 0.0025,
        "temperature": 3.0,
        "noise_knots": None,
        "num_samples": 14,
        "gamma": 0.97,
        "terminal_alpha": "goal",
        "cost": {"w_v": 7.0, "control_cost": "perturbation"},
        "seed": 11,
        "nthread": 3,
    }
    path = make_value(
        tmp_path / "v.npz", "slope", 17, train_config={"controller": trained_ctrl}
    )
    goal_toml = tmp_path / "goal.toml"
    goal_toml.write_text('[controller]\nterminal_alpha = "goal"\n')
    cfg, trained = _track("--task", "slope", "--value", path)
    spec = spec_from_checkpoint(path)
    assert cfg.controller == spec.controller == trained.controller
    c = spec.controller
    assert (c.horizon, c.model_dt, c.temperature, c.noise_knots) == (
        17,
        0.0025,
        3.0,
        None,
    )
    assert (c.num_samples, c.gamma) == (14, 0.97)
    assert c.cost == CostConfig(w_v=7.0, control_cost="perturbation")
    # the training run's seed, thread count and terminal goal slope stay the run's
    assert (c.seed, c.nthread) == (0, None)
    assert c.terminal_alpha == DEFAULT_TERMINAL_ALPHA == "state"
    assert spec.task == DiabloTask.for_controller("slope", c)
    assert spec.task.terminal_alpha == "state" and spec.task.cost.w_v == 7.0
    # which the run sets: a --config or flag, as any other setting
    cfg, _ = _track("--task", "slope", "--value", path, "--config", str(goal_toml))
    assert cfg.controller.terminal_alpha == "goal"
    assert cfg.controller.num_samples == 14


# --------------------------------------- the generic MPC is the Diablo MPC


def _plant_states(plant: DiabloPlant, controller, goals, n: int):
    """``n`` cycles of ``controller`` on ``plant``: (states, commands, infos)."""
    plant.reset()
    states, us, infos = [], [], []
    for _ in range(n):
        x = plant.mpc_state().copy()
        u, info = controller.act(x, goals)
        states.append(x)
        us.append(u.copy())
        infos.append((info.cost, info.plan.copy(), info.weights.copy()))
        plant.set_command(u)
        plant.step(10)
    return states, us, infos


@pytest.mark.parametrize("kind", ["flat", "slope"])
def test_value_mpc_on_the_diablo_task_is_the_diablo_mpc_bit_for_bit(kind):
    name = "flat" if kind == "flat" else "slope_dr"
    trained = load_value(shipped_value(name), kind=kind, max_batch=8)
    # the controller it was trained with (its observation form included)
    cfg = replace(trained.controller, horizon=12, num_samples=8, seed=7, nthread=0)
    terrain = Slope(8.0) if kind == "slope" else None
    goal = [0.4, 0.2, 8.0][: trained.goal_dim]
    goals = np.tile(goal, (cfg.horizon + 1, 1))
    task = cfg.task(kind)
    assert list(task.obs_names) == list(trained.meta["obs_layout"])
    diablo = DiabloMPC(
        cfg,
        terrain=terrain,
        value=trained.value,
        goal_dim=trained.goal_dim,
        support=trained.support,
    )
    generic = ValueMPC(
        task, cfg, scene=terrain, value=trained.value, support=trained.support
    )
    try:
        assert diablo.task == generic.task
        a = _plant_states(DiabloPlant(terrain), diablo, goals, 6)
        b = _plant_states(DiabloPlant(terrain), generic, goals, 6)
        for k in range(6):
            np.testing.assert_array_equal(a[0][k], b[0][k])  # the same states
            np.testing.assert_array_equal(a[1][k], b[1][k])  # the same commands
            assert a[2][k][0] == b[2][k][0]
            np.testing.assert_array_equal(a[2][k][1], b[2][k][1])
            np.testing.assert_array_equal(a[2][k][2], b[2][k][2])
        # from one state, the same command again after a reset with a seed
        x = a[0][3]
        diablo.reset(seed=5)
        generic.reset(seed=5)
        np.testing.assert_array_equal(diablo.act(x, goals)[0], generic.act(x, goals)[0])
        # and it is the value that shapes them: without it the commands differ
        plain = ValueMPC(task, cfg, scene=terrain)
        try:
            c = _plant_states(DiabloPlant(terrain), plain, goals, 6)
        finally:
            plain.close()
        assert any(not np.array_equal(u, v) for u, v in zip(a[1], c[1], strict=True))
    finally:
        diablo.close()
        generic.close()


# ------------------------------------------------------- the value's clip


def _rollouts(mpc: ValueMPC, K: int, fallen_rows: list[int]) -> RolloutBatch:
    """A batch of K standing rollouts; those in ``fallen_rows`` end on their side."""
    m = mpc.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_forward(m, d)
    nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    upright = d.sensordata.copy()
    d.qpos[3:7] = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)  # on its side
    mujoco.mj_forward(m, d)
    side = d.sensordata.copy()
    H = mpc.horizon
    sd = np.tile(upright, (K, H + 1, 1))
    sd[fallen_rows, -1] = side
    return RolloutBatch(
        states=np.zeros((K, H + 1, nstate)),
        sensordata=sd,
        controls=np.zeros((K, H, m.nu)),
        noise=np.zeros((K, H, m.nu)),
        nominal=np.zeros((H, m.nu)),
        goals=np.tile([0.5, 0.0], (H + 1, 1)),
    )


@pytest.mark.parametrize("gamma", [0.99, 0.9])
def test_the_terminal_value_is_clipped_and_a_fall_gets_the_largest_value(gamma):
    K = 8
    # a NaN is undefined: the worst
    outputs = np.array([-1e12, np.nan, 0.0, 5.0, 1e12, np.inf, -np.inf, 3.0])
    calls = []

    def stub(obs, goal):
        calls.append((obs.shape, np.shape(goal)))
        return outputs.copy()

    task = DiabloTask(kind="flat")
    cfg = ControllerConfig(horizon=4, num_samples=K, gamma=gamma, nthread=0)
    mpc = ValueMPC(task, cfg, value=stub)
    try:
        vmax = max_stage_cost(task.cost) / (1 - gamma)
        assert task.max_stage_cost == max_stage_cost(CostConfig()) == 18.0
        assert mpc.value_max == pytest.approx(vmax, rel=1e-12)
        upright = _rollouts(mpc, K, fallen_rows=[])
        assert not task.fallen(upright.sensordata[:, -1]).any()
        v = mpc._terminal(upright)
        assert calls[-1] == ((K, 20), (2,))
        assert np.all((v >= 0.0) & (v <= mpc.value_max))
        np.testing.assert_array_equal(
            v, [0.0, mpc.value_max, 0.0, 5.0, mpc.value_max, mpc.value_max, 0.0, 3.0]
        )
        # a rollout that ends fallen gets exactly c_max / (1 - gamma), whatever V
        # says there (here a cheap 0, 5 and 3)
        fell = [2, 3, 7]
        batch = _rollouts(mpc, K, fallen_rows=fell)
        assert task.fallen(batch.sensordata[:, -1]).nonzero()[0].tolist() == fell
        v = mpc._terminal(batch)
        assert np.all(v[fell] == mpc.value_max)
        np.testing.assert_array_equal(
            np.delete(v, fell), [0.0, mpc.value_max, mpc.value_max, mpc.value_max, 0.0]
        )
    finally:
        mpc.close()


def test_the_clip_holds_inside_a_real_mppi_step():
    """Through MPPI itself: whatever a stub V returns, the terminal cost the
    solver adds is in [0, c_max / (1 - gamma)]."""
    rng = np.random.default_rng(0)
    seen = []
    cfg = ControllerConfig(horizon=6, num_samples=10, nthread=0, seed=2)

    def stub(obs, goal):
        return rng.choice([-1e9, 1e9, -3.0, 2.0], size=obs.shape[0])

    mpc = ValueMPC(DiabloTask(kind="flat"), cfg, value=stub)
    terminal = mpc.mppi.terminal_cost

    def spy(batch):
        v = terminal(batch)
        seen.append(v.copy())
        return v

    mpc.mppi.terminal_cost = spy
    try:
        x = DiabloPlant(None).mpc_state().copy()
        goals = np.tile([0.5, 0.0], (cfg.horizon + 1, 1))
        for _ in range(3):
            mpc.act(x, goals)
    finally:
        mpc.close()
    assert seen, "the terminal value was not called"
    v = np.concatenate(seen)
    assert np.all((v >= 0.0) & (v <= mpc.value_max))
    assert {0.0, 2.0, mpc.value_max} <= set(v.tolist())


# --------------------------------------------------------------- layering

SRC = Path(gcmpc.__file__).resolve().parent


def test_inference_imports_no_torch():
    """The Diablo controller and its checkpoints run without torch: importing them,
    loading a shipped value and running a cycle leaves torch unimported."""
    code = textwrap.dedent(
        """
        import sys
        import gcmpc.diablo.controller, gcmpc.diablo.values
        assert "torch" not in sys.modules, "import"
        import numpy as np
        from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
        from gcmpc.diablo.plant import DiabloPlant
        from gcmpc.diablo.values import load_value, shipped_value
        trained = load_value(shipped_value("flat"), kind="flat")
        cfg = ControllerConfig(horizon=4, num_samples=4, nthread=0)
        mpc = DiabloMPC(cfg, value=trained.value)
        u, _ = mpc.act(DiabloPlant(None).mpc_state(), np.zeros((5, 2)))
        mpc.close()
        assert np.all(np.isfinite(u))
        assert "torch" not in sys.modules, "run"
        print("ok")
        """
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def _imports(path: Path, root: Path = SRC) -> list[tuple[int, str]]:
    """(line, module) of every import in the module at ``path`` of the package at
    ``root``, nested ones included: ``from gcmpc import x`` counts as ``gcmpc.x``,
    relative imports are resolved, ``import_module("...")`` is read."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = list(path.relative_to(root.parent).parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package[: len(package) - (node.level - 1)]
                base = ".".join([*up, base] if base else up)
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and _called(node) == "import_module":
            arg = node.args[0] if node.args else None
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append((node.lineno, arg.value))
            elif isinstance(arg, ast.JoinedStr) and arg.values:
                head = arg.values[0]
                if isinstance(head, ast.Constant):
                    out.append((node.lineno, str(head.value).rstrip(".")))
    return out


def _called(call: ast.Call) -> str:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")


def _under(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _violations(allowed: tuple[str, ...], forbidden: str) -> list[str]:
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if rel.startswith(allowed) or rel in allowed:
            continue
        for line, mod in _imports(path):
            if _under(mod, forbidden):
                bad.append(f"gcmpc/{rel}:{line} imports {mod}")
    return bad


def test_the_import_scan_sees_every_form_of_import(tmp_path):
    assert len(list(SRC.rglob("*.py"))) > 20
    cli = {m for _, m in _imports(SRC / "cli.py")}
    assert any(_under(m, "gcmpc.commands") for m in cli)  # import_module(f"...")
    found = {m for _, m in _imports(SRC / "diablo" / "values.py")}
    assert {"gcmpc.diablo.controller", "gcmpc.value"} <= found
    # relative and nested imports resolve too
    fake = tmp_path / "gcmpc" / "diablo" / "x.py"
    fake.parent.mkdir(parents=True)
    fake.write_text(
        "from . import task\n"
        "def f():\n"
        "    from ..commands import track\n"
        "    import gcmpc.loop as loop\n"
    )
    mods = {m for _, m in _imports(fake, tmp_path / "gcmpc")}
    assert {"gcmpc.diablo.task", "gcmpc.commands.track", "gcmpc.loop"} <= mods


def test_only_the_diablo_commands_and_experiments_import_the_diablo():
    bad = _violations(("diablo/", "commands/", "experiments/"), "gcmpc.diablo")
    assert not bad, "generic modules import the Diablo:\n" + "\n".join(bad)


def test_no_library_module_imports_the_commands():
    bad = _violations(("commands/", "cli.py"), "gcmpc.commands")
    assert not bad, "library modules import gcmpc.commands:\n" + "\n".join(bad)


def test_spins_are_the_base_yaw_rate_beyond_the_threshold():
    from types import SimpleNamespace

    from gcmpc.diablo.scenarios import SPIN_YAW_RATE, max_abs_yaw_rate, spins

    actual = np.array([[0.1, 0.5], [0.2, -6.0], [0.3, 1.0]])
    assert max_abs_yaw_rate(SimpleNamespace(actual=actual)) == 6.0
    assert max_abs_yaw_rate(SimpleNamespace(actual=np.zeros((0, 2)))) == 0.0
    results = [
        {"metrics": {"max_abs_yaw_rate": SPIN_YAW_RATE + 0.1}},
        {"metrics": {"max_abs_yaw_rate": SPIN_YAW_RATE}},  # at the threshold: no
        {"metrics": {}},  # kept from before the metric existed
    ]
    assert spins(results) == 1
