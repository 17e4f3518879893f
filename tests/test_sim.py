"""The plant loop: balance, bit-for-bit repeatability, early stop, constant goals."""

import numpy as np
import pytest

from gcmpc.diablo.controller import ControllerConfig, DiabloMPC
from gcmpc.diablo.plant import DiabloPlant
from gcmpc.loop import ConstantGoal, SimConfig, run_episode

# short horizon and few samples: still balances at 0.3 m/s on flat ground
SMALL = dict(horizon=30, num_samples=16, seed=0)


def _episode(duration_s: float, **kw):
    controller = DiabloMPC(ControllerConfig(**{**SMALL, **kw}))
    try:
        return run_episode(
            DiabloPlant(None),
            controller,
            ConstantGoal([0.3, 0.0]),
            task=controller.task,
            sim=SimConfig(duration_s=duration_s),
        )
    finally:
        controller.close()


def test_flat_episode_balances_and_repeats_bit_for_bit_across_threads():
    a = _episode(2.0, nthread=2)
    b = _episode(2.0, nthread=1)
    assert not a.metrics.fell
    assert a.metrics.cycles == 200
    assert not a.metrics.interrupted
    # every sample is rolled out independently: the thread count and scheduling
    # must not change a single bit
    for name in ("pose", "goals", "actual", "stage_cost"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), name)
    assert a.metrics.cumulative_cost == b.metrics.cumulative_cost
    # the cost by term: per cycle they sum to the stage cost, over the episode to
    # the cumulative cost
    assert (
        set(a.cost_terms) == set(a.metrics.cost_terms) == {"speed", "yaw_rate", "tip"}
    )
    np.testing.assert_allclose(sum(a.cost_terms.values()), a.stage_cost, rtol=1e-12)
    assert sum(a.metrics.cost_terms.values()) == pytest.approx(
        a.metrics.cumulative_cost, rel=1e-12
    )
    assert a.metrics.cost_terms["speed"] > 0 and a.metrics.cost_terms["tip"] == 0
    # it moves forward, roughly at the goal speed
    assert 0.2 < a.pose[-1, 0] < 0.9


def test_a_fall_charges_the_cycles_left_as_a_cost_term_of_its_own():
    class Still:  # wheels and legs held: the robot tips over
        horizon = 5

        def reset(self):
            pass

        def act(self, state, goals):
            return np.zeros(6), None

    task = ControllerConfig().task("flat")
    ep = run_episode(
        DiabloPlant(None),
        Still(),
        ConstantGoal([0.3, 0.0]),
        task=task,
        sim=SimConfig(duration_s=2.0),
    )
    m = ep.metrics
    assert m.fell and 0 < m.cycles < 200
    lived = ep.stage_cost[: m.cycles]
    assert m.cost_terms["fallen"] == pytest.approx(
        (200 - m.cycles) * task.max_stage_cost
    )
    # the terms of the cycles lived are the per-cycle traces' sums; the tip cost
    # fired on the way down
    for name in ("speed", "yaw_rate", "tip"):
        assert len(ep.cost_terms[name]) == m.cycles
        assert m.cost_terms[name] == pytest.approx(np.sum(ep.cost_terms[name]))
    assert m.cost_terms["tip"] > 0
    np.testing.assert_allclose(sum(ep.cost_terms.values()), lived, rtol=1e-12)
    assert sum(m.cost_terms.values()) == pytest.approx(m.cumulative_cost, rel=1e-12)


def test_stop_ends_the_episode_with_partial_results():
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 5

    controller = DiabloMPC(ControllerConfig(horizon=10, num_samples=8))
    try:
        ep = run_episode(
            DiabloPlant(None),
            controller,
            ConstantGoal([0.0, 0.0]),
            task=controller.task,
            sim=SimConfig(duration_s=1.0),
            stop=stop,
        )
    finally:
        controller.close()
    assert ep.metrics.interrupted
    assert ep.metrics.cycles == 5
    assert len(ep.pose) == 5 and len(ep.compute_ms) == 5
    assert np.isfinite(ep.metrics.cumulative_cost)


def test_constant_goal_repeats():
    dt = 0.01
    g = ConstantGoal([0.4, -0.5]).goals(0.0, None, H=5, dt=dt)
    assert g.shape == (6, 2)
    np.testing.assert_array_equal(g, [[0.4, -0.5]] * 6)
    g3 = ConstantGoal((0.4, -0.5, 10.0))
    assert g3.goal_dim == 3
    np.testing.assert_array_equal(g3.goals(0.0, None, H=3, dt=dt)[:, 2], 10.0)
    for bad in ([], [np.nan, 0.0], [[1.0, 0.0]]):
        with pytest.raises(ValueError, match="goal must be"):
            ConstantGoal(bad)
    with pytest.raises(ValueError, match="horizon H"):
        ConstantGoal([1.0, 0.0]).goals(0.0, None, H=0, dt=dt)


class RecordingPlant:
    """Counts steps and records the command each step ran on."""

    def __init__(self):
        self.u = None
        self.log = []

    def set_command(self, u):
        self.u = u

    def step(self, n):
        self.log += [self.u] * n


def test_until_arrival_the_plant_holds_or_follows_the_previous_plan_in_time():
    from gcmpc.loop import _run_until_arrival

    plan = ["k0", "k1", "k2", "k3"]
    p = RecordingPlant()
    p.set_command("old")
    _run_until_arrival(p, 4, 10, None)
    assert p.log == ["old"] * 4
    # knot 1 covers this cycle, knot 2 the next period of a late command
    p = RecordingPlant()
    _run_until_arrival(p, 13, 10, plan)
    assert p.log == ["k1"] * 10 + ["k2"] * 3
    p = RecordingPlant()
    _run_until_arrival(p, 45, 10, plan)  # past the plan's end: its last knot
    assert p.log == ["k1"] * 10 + ["k2"] * 10 + ["k3"] * 25
    p = RecordingPlant()
    _run_until_arrival(p, 0, 10, plan)
    assert p.log == []


def test_realtime_latency_modes():
    from dataclasses import replace

    with pytest.raises(ValueError, match="sim.latency"):
        SimConfig(latency="ahead")

    class NoPredict:
        horizon = 5

        def reset(self):
            pass

        def act(self, state, goals):
            return np.zeros(6), None

    plant = DiabloPlant(None)
    with pytest.raises(ValueError, match="predict"):
        run_episode(
            plant,
            NoPredict(),
            ConstantGoal(np.zeros(2)),
            task=ControllerConfig().task("flat"),
            sim=SimConfig(duration_s=0.05, realtime=True, latency="predict"),
        )
    # the default, "next", plans such a controller's commands from the state
    # measured now, a period before they apply
    assert SimConfig().latency == "next"
    ep = run_episode(
        DiabloPlant(None),
        NoPredict(),
        ConstantGoal(np.zeros(2)),
        task=ControllerConfig().task("flat"),
        sim=SimConfig(duration_s=0.05, realtime=True),
    )
    assert ep.metrics.cycles == 5
    # "plan" and "predict" run with the value MPC (its plan, its predict)
    cfg = ControllerConfig(horizon=10, num_samples=8, nthread=0, seed=0)
    for latency in ("plan", "predict", "next", "async"):
        plant = DiabloPlant(None)
        with DiabloMPC(cfg) as mpc:
            ep = run_episode(
                plant,
                mpc,
                ConstantGoal(np.array([0.3, 0.0])),
                task=mpc.task,
                sim=replace(SimConfig(duration_s=0.3), realtime=True, latency=latency),
            )
        assert not ep.metrics.fell
        # the plant ran the episode's time (late cycles make fewer of them)
        assert plant.time >= 0.3 - 1e-9 and 0 < ep.metrics.cycles <= 30


@pytest.mark.parametrize("ms", [6, 10])
def test_value_mpc_predicts_the_state_after_the_latency(ms):
    # 6 ms (more than one of the MPC's own 5 ms steps, less than two) and 10 ms
    cfg = ControllerConfig(horizon=10, num_samples=8, nthread=0)
    plant = DiabloPlant(None)
    state = plant.mpc_state().copy()
    with DiabloMPC(cfg) as mpc:
        u = mpc.task.nominal_control(mpc.model)
        ahead = mpc.predict(state, u, ms / 1e3).copy()
        assert ahead[0] == pytest.approx(state[0] + ms / 1e3)  # the state's time
        assert mpc.model.opt.timestep == cfg.model_dt
        # the same as the plant itself runs over those ms, to the model's error
        plant.set_command(u)
        plant.step(ms)
        after = plant.mpc_state()
        moved = np.abs(after - state).max()
        assert moved > 0
        assert np.abs(ahead - after).max() < 0.5 * moved


def _on_the_field():
    """The sloped field, a small MPC's settings, the plant standing on the slope
    and a constant goal over that MPC's horizon."""
    from gcmpc.diablo.terrain import SlopedField

    terrain = SlopedField()
    cfg = ControllerConfig(horizon=6, num_samples=6, nthread=0, seed=1)
    plant = DiabloPlant(terrain)
    plant.reset((1.0, -1.0, 0.5))  # on the slope
    goals = np.tile([0.4, 0.0], (cfg.horizon + 1, 1))
    return terrain, cfg, plant, goals


def test_a_prediction_on_the_sloped_field_stands_on_the_mpcs_scene():
    # the MPC's planes under the wheels: a prediction before any cycle poses
    # them from its state; one after a cycle steps on them as posed, and leaves
    # the MPC planning what an MPC that never predicted plans
    terrain, cfg, plant, goals = _on_the_field()
    state = plant.mpc_state().copy()
    with DiabloMPC(cfg, terrain=terrain) as mpc, DiabloMPC(cfg, terrain=terrain) as ref:
        u = mpc.task.nominal_control(mpc.model)
        planes = [mpc.model.body(n).id for n in ("terrain_local_left_wheel",)]
        assert np.allclose(mpc.model.body_pos[planes], 0.0)  # not posed yet
        ahead = mpc.predict(state, u, 0.01).copy()
        x, y, z = mpc.model.body_pos[planes[0]]
        assert np.hypot(x - 1.0, y + 1.0) < 0.3  # under the wheel
        assert z == pytest.approx(float(terrain.height(x, y)), abs=1e-9) and z > 0.01
        assert ahead[0] == pytest.approx(state[0] + 0.01)
        dt = mpc.model.opt.timestep
        u1, a = mpc.act(state, goals)
        mpc.predict(ahead, u1, 0.01)
        assert mpc.model.opt.timestep == dt  # the rollouts' step again
        u2, b = mpc.act(ahead, goals)
        r1, c = ref.act(state, goals)
        r2, d = ref.act(ahead, goals)
    np.testing.assert_array_equal(u1, r1)
    np.testing.assert_array_equal(u2, r2)
    np.testing.assert_array_equal(b.sample_costs, d.sample_costs)


def test_a_cycle_readied_in_the_last_ones_slack_keeps_the_scene_posed_there():
    # ready(state) poses the planes under the wheels of that state; the next
    # act plans on them as posed, as an MPC posed from that state plans, and
    # the act after it poses them again from its own state
    terrain, cfg, plant, goals = _on_the_field()
    before = plant.mpc_state().copy()
    plant.step(50)  # another pose under the wheels
    state = plant.mpc_state().copy()
    with DiabloMPC(cfg, terrain=terrain) as mpc, DiabloMPC(cfg, terrain=terrain) as ref:
        plane = mpc.model.body("terrain_local_left_wheel").id
        ref.prepare(before)
        posed = ref.model.body_pos[plane].copy()
        mpc.ready(before)
        np.testing.assert_array_equal(mpc.model.body_pos[plane], posed)
        u, a = mpc.act(state, goals)
        np.testing.assert_array_equal(mpc.model.body_pos[plane], posed)
        r, b = ref.mppi.step(state, goals)  # on the planes posed from before
        np.testing.assert_array_equal(u, r)
        np.testing.assert_array_equal(a.sample_costs, b.sample_costs)
        mpc.act(state, goals)  # not readied: posed from its own state
        assert not np.array_equal(mpc.model.body_pos[plane], posed)


def test_the_loop_tells_the_controller_when_its_cycle_began():
    import time

    class Recording:
        horizon = 5

        def __init__(self):
            self.lead = []

        def reset(self):
            pass

        def act(self, state, goals, *, started=None):
            self.lead.append(time.perf_counter() - started)
            return np.zeros(6), None

    rec = Recording()
    ep = run_episode(
        DiabloPlant(None),
        rec,
        ConstantGoal(np.zeros(2)),
        task=ControllerConfig().task("flat"),
        sim=SimConfig(duration_s=0.05),
    )
    # the state conversion and the upper layer ran before act, inside the cycle
    # the loop times: act sees them as already spent, no more than that
    assert len(rec.lead) == ep.metrics.cycles == 5
    spent = zip(rec.lead, ep.compute_ms, strict=True)
    assert all(0.0 < lead < 1e-3 * c for lead, c in spent)


class LabelledPlant:
    """The Diablo plant, standing on zero torques, that logs per plant step the
    label (entry 0) of the command the loop gave it."""

    def __init__(self):
        self.inner = DiabloPlant(None)
        self.label = None
        self.log = []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def set_command(self, u):
        self.label = float(u[0])
        self.inner.set_command(np.zeros(6))

    def step(self, n):
        self.log += [self.label] * n
        self.inner.step(n)


class Labelled:
    """A controller whose every call costs ``ms`` on the loop's clock and returns
    the plan [100 n + j for knots j], n counting the calls."""

    horizon = 5

    def __init__(self, now: list, ms: float):
        self.now, self.ms, self.n = now, ms, 0
        self.goals = []  # the goals of every call
        self.predicted = []  # (label of u, duration_s) of every predict call

    def reset(self):
        self.n = 0

    def predict(self, state, u, duration_s):
        self.predicted.append((float(u[0]), duration_s))
        return state

    def act(self, state, goals):
        from types import SimpleNamespace

        self.goals.append(np.array(goals))
        self.now[0] += self.ms * 1e-3
        plan = np.repeat(100.0 * self.n + np.arange(5.0)[:, None], 6, axis=1)
        self.n += 1
        return plan[0], SimpleNamespace(plan=plan, samples=8)


class Clocked:
    """Goals that carry their own time: g_i = (t + i dt, 0)."""

    def goals(self, t, pose, *, H, dt):
        return np.c_[t + dt * np.arange(H + 1), np.zeros(H + 1)]


class Posed:
    """Goals that carry their time and the x of the pose they start from:
    g_i = (t + i dt, x)."""

    def goals(self, t, pose, *, H, dt):
        return np.c_[t + dt * np.arange(H + 1), np.full(H + 1, pose[0])]


class Ahead(Labelled):
    """:class:`Labelled` whose prediction moves the robot 1 m along x."""

    def predict(self, state, u, duration_s):
        super().predict(state, u, duration_s)
        ahead = state.copy()
        ahead[1] += 1.0  # the surrogate state's qpos[0], after its time
        return ahead


def _labelled_run(
    latency: str,
    ms: float,
    delay_ms: float | None = None,
    *,
    controller_cls=Labelled,
    planner=None,
    goals_from: str = "measured",
    early_goals: bool = False,
    early_scene: bool = False,
    planner_ms: float = 0.0,
):
    now = [0.0]
    plant = LabelledPlant()
    controller = controller_cls(now, ms)
    sim = SimConfig(
        duration_s=0.06,
        realtime=True,
        latency=latency,
        delay_ms=delay_ms,
        goals_from=goals_from,
        early_goals=early_goals,
        early_scene=early_scene,
    )
    inner = Clocked() if planner is None else planner
    calls = []  # the controller calls made before each call of the upper layer

    class Timed:  # the upper layer, at planner_ms a call on the loop's clock
        def goals(self, t, pose, *, H, dt):
            calls.append(controller.n)
            now[0] += planner_ms * 1e-3
            return inner.goals(t, pose, H=H, dt=dt)

    ep = run_episode(
        plant,
        controller,
        Timed(),
        task=ControllerConfig().task("flat"),
        sim=sim,
        clock=lambda: now[0],
    )
    ep.extra["controller"] = controller
    ep.extra["planner_calls"] = calls
    return plant.log, ep


def test_async_planner_plans_back_to_back_and_the_plant_follows_its_newest_plan():
    log, ep = _labelled_run("async", 13.0)
    # plan n starts from the state at 13 n ms and arrives 13 ms later, at knot 1
    # of its own clock; knot 2 follows a period after the plan's start
    assert log == (
        [None] * 13
        + [1.0] * 7 + [2.0] * 6
        + [101.0] * 7 + [102.0] * 6
        + [201.0] * 7 + [202.0] * 6
        + [301.0] * 7 + [302.0]
    )  # fmt: skip
    m = ep.metrics
    assert m.cycles == 6 and len(ep.t) == 6  # the loop itself never waits
    np.testing.assert_allclose(ep.t, np.arange(6) * 0.01)
    assert m.plans == 5 and m.deadline_misses == 5  # plans that took >= a period
    assert ep.late.tolist() == [True] * 5  # per plan, as compute_ms
    # the plan followed at the cycles at 20, 30, 40 and 50 ms: made 20, 17, 14
    # and 24 ms before
    assert m.plan_age_ms == pytest.approx({"p50": 18.5, "p99": 23.88, "max": 24.0})
    assert len(ep.compute_ms) == 5 and np.allclose(ep.compute_ms, 13.0)

    log, ep = _labelled_run("async", 4.0)  # on time: knot 0 at once
    assert log[:8] == [None] * 4 + [0.0] * 4
    assert ep.metrics.deadline_misses == 0


def test_late_commands_delay_the_next_cycle_on_the_plants_clock():
    log, ep = _labelled_run("hold", 13.0)
    # each command arrives 13 ms after its cycle's start, which starts the next
    # cycle then, its goals and log at the plant's time
    assert log == [None] * 13 + [0.0] * 13 + [100.0] * 13 + [200.0] * 13 + [300.0] * 13
    assert ep.metrics.cycles == 5 and ep.metrics.deadline_misses == 5
    assert ep.late.tolist() == [True] * 5 and "late" in ep.traces()
    np.testing.assert_allclose(ep.t, np.arange(5) * 0.013)
    assert len(ep.stage_cost) == 5
    log, ep = _labelled_run("hold", 4.0)
    assert ep.metrics.cycles == 6 and ep.metrics.deadline_misses == 0
    assert ep.late.tolist() == [False] * 6
    assert log[:14] == [None] * 4 + [0.0] * 10


def test_next_applies_each_command_from_the_next_cycle_planned_from_there():
    log, ep = _labelled_run("next", 4.0)
    # the first period runs the plant's own command; call n's from period n + 1
    assert (
        log
        == [None] * 10
        + [0.0] * 10
        + [100.0] * 10
        + [200.0] * 10
        + [300.0] * 10
        + [400.0] * 10
    )
    assert ep.metrics.cycles == 6 and ep.metrics.deadline_misses == 0
    c = ep.extra["controller"]
    # from the second cycle on it plans from the state a period ahead, under the
    # command the plant runs until then
    assert c.predicted == [(0.0, 0.01), (100.0, 0.01), (200.0, 0.01), (300.0, 0.01),
                           (400.0, 0.01)]  # fmt: skip
    # towards the goals from a period ahead on: g_1..g_(H+1); the log keeps g_0
    for k, g in enumerate(c.goals):
        np.testing.assert_allclose(g[:, 0], 0.01 * k + 0.01 * np.arange(1, 7))
    np.testing.assert_allclose(ep.goals[:, 0], 0.01 * np.arange(6))

    # 9.5 ms is on time here (due at 10 ms); 13 ms is late: the cycle after it
    # starts when it arrives, the plant following the previous plan until then
    on_time = _labelled_run("next", 9.5)[1]
    assert on_time.metrics.deadline_misses == 0 and not on_time.late.any()
    log, ep = _labelled_run("next", 13.0)
    assert log == (
        [None] * 13
        + [0.0] * 10 + [1.0] * 3
        + [100.0] * 10 + [101.0] * 3
        + [200.0] * 10 + [201.0] * 3
        + [300.0] * 10 + [301.0] * 3
    )  # fmt: skip
    assert ep.metrics.cycles == 5 and ep.metrics.deadline_misses == 5


@pytest.mark.parametrize("latency", ["next", "predict"])
def test_a_plan_from_a_predicted_state_gets_the_goals_from_there(latency):
    x0 = DiabloPlant(None).pose()[0]
    runs = {
        g: _labelled_run(latency, 4.0, controller_cls=Ahead, planner=Posed(),
                         goals_from=g)[1]
        for g in ("predicted", "measured")
    }  # fmt: skip
    for g, ep in runs.items():
        c = ep.extra["controller"]
        assert len(c.goals) == 6 and len(c.predicted) == 5
        # the first plan starts now; the others where the prediction put the
        # robot ("predicted"), at that time, or from the pose measured now
        for k, goals in enumerate(c.goals):
            ahead = k > 0 and g == "predicted"
            # "next": a period from now either way; "predict": at the latency
            # (the 4 ms delays) or, from the pose now, at once
            lead = 0.01 if latency == "next" else (0.004 if ahead else 0.0)
            np.testing.assert_allclose(
                goals[:, 0], ep.t[k] + lead + 0.01 * np.arange(6)
            )
            moved = 1.0 if ahead else 0.0
            np.testing.assert_allclose(goals[:, 1], x0 + moved, atol=1e-3)
        # the log keeps the goal at the pose and time measured now
        np.testing.assert_allclose(ep.goals[:, 0], ep.t)
        np.testing.assert_allclose(ep.goals[:, 1], x0, atol=1e-3)
    with pytest.raises(ValueError, match="sim.goals_from"):
        SimConfig(goals_from="now")


def test_early_goals_are_made_in_the_slack_from_where_the_last_plan_starts():
    x0 = DiabloPlant(None).pose()[0]
    runs = {
        early: _labelled_run("next", 4.0, controller_cls=Ahead, planner=Posed(),
                             early_goals=early)[1]
        for early in (False, True)
    }  # fmt: skip
    for early, ep in runs.items():
        c = ep.extra["controller"]
        assert len(c.goals) == 6 and ep.metrics.deadline_misses == 0
        for k, goals in enumerate(c.goals):
            # a period from now either way; from the pose the last plan started
            # from (the prediction moved it 1 m) or from the pose measured at
            # the cycle's start (the first two cycles: the first plans from the
            # state now, without a prediction of the second's start)
            np.testing.assert_allclose(goals[:, 0], ep.t[k] + 0.01 * np.arange(1, 7))
            moved = 1.0 if early and k > 1 else 0.0
            np.testing.assert_allclose(goals[:, 1], x0 + moved, atol=1e-3)
        np.testing.assert_allclose(ep.goals[:, 0], ep.t)  # the log: the goal now
    # the controller calls before each call of the upper layer: once a cycle
    # before its plan, or, early, after the second cycle's plan for the third
    # cycle and so on (the last for a cycle the episode does not reach)
    assert runs[False].extra["planner_calls"] == list(range(6))
    assert runs[True].extra["planner_calls"] == list(range(7))
    # a late command: the next cycle makes its own goals at its start
    late = _labelled_run("next", 13.0, controller_cls=Ahead, planner=Posed(),
                         early_goals=True)[1]  # fmt: skip
    assert late.metrics.deadline_misses == 5
    for goals in late.extra["controller"].goals:
        np.testing.assert_allclose(goals[:, 1], x0, atol=1e-3)
    # elsewhere it does nothing: "hold" plans from the state now, with its goals
    hold = [_labelled_run("hold", 4.0, early_goals=e)[1] for e in (False, True)]
    np.testing.assert_array_equal(hold[0].goals, hold[1].goals)
    # nor with goals from the predicted pose, which a cycle makes itself
    predicted = [
        _labelled_run("next", 4.0, controller_cls=Ahead, planner=Posed(),
                      goals_from="predicted", early_goals=e)[1]
        for e in (False, True)
    ]  # fmt: skip
    for a, b in zip(*(r.extra["controller"].goals for r in predicted), strict=True):
        np.testing.assert_array_equal(a, b)
    assert SimConfig().early_goals  # the default


def test_the_controller_is_readied_in_the_slack_for_the_cycle_after():
    class Readied(Ahead):
        def __init__(self, now, ms):
            super().__init__(now, ms)
            self.readied = []  # (controller calls before, x of the state)

        def ready(self, state):
            self.readied.append((self.n, float(state[1])))

    x0 = DiabloPlant(None).mpc_state()[1]
    runs = {
        scene: _labelled_run("next", 4.0, controller_cls=Readied, early_goals=True,
                             early_scene=scene)[1]
        for scene in (False, True)
    }  # fmt: skip
    assert runs[False].extra["controller"].readied == []  # only when asked
    # after each plan from the second on, from the state it starts from
    readied = runs[True].extra["controller"].readied
    assert [n for n, _ in readied] == [2, 3, 4, 5, 6]
    np.testing.assert_allclose([x for _, x in readied], x0 + 1.0, atol=1e-3)
    late = _labelled_run("next", 13.0, controller_cls=Readied, early_goals=True,
                         early_scene=True)[1]  # fmt: skip
    assert late.extra["controller"].readied == []  # no slack after a late one
    alone = _labelled_run("next", 4.0, controller_cls=Readied, early_goals=False,
                          early_scene=True)[1]  # fmt: skip
    assert alone.extra["controller"].readied == []  # the goals' slack only


def test_slack_work_past_the_period_counts_as_the_next_cycles():
    # the controller takes 6 ms and the upper layer 3: a cycle that makes its
    # own goals takes 9 ms (the first two); early, the goals end 2 ms into the
    # next period, which that cycle pays for (2 + 6 ms), and 1 ms into the one
    # after
    ep = _labelled_run(
        "next", 6.0, controller_cls=Ahead, planner_ms=3.0, early_goals=True
    )[1]
    np.testing.assert_allclose(ep.compute_ms, [9.0, 9.0, 8.0, 7.0, 6.0, 6.0])
    assert ep.metrics.deadline_misses == 0
    ep = _labelled_run("next", 6.0, planner_ms=3.0)[1]
    np.testing.assert_allclose(ep.compute_ms, 9.0)
    # with a fixed delay the command is out at that time: 8 + 3 ms, 1 ms past
    ep = _labelled_run(
        "next",
        6.0,
        delay_ms=8.0,
        controller_cls=Ahead,
        planner_ms=3.0,
        early_goals=True,
    )[1]
    np.testing.assert_allclose(ep.compute_ms, [9.0, 9.0, 7.0, 7.0, 7.0, 7.0])


def test_a_fixed_delay_replaces_the_measured_compute_time():
    # the controller's clock says 13 ms a call; the plant sees 4 ms
    fixed, ep = _labelled_run("hold", 13.0, delay_ms=4.0)
    assert fixed == _labelled_run("hold", 4.0)[0]
    assert ep.metrics.deadline_misses == 0
    assert np.allclose(ep.compute_ms, 13.0)  # what it took is still reported
    with pytest.raises(ValueError, match="sim.realtime"):
        SimConfig(delay_ms=4.0)
    with pytest.raises(ValueError, match="delay_ms"):
        SimConfig(realtime=True, delay_ms=-1.0)


def test_a_real_time_run_without_delay_is_the_lock_step_run():
    cfg = ControllerConfig(horizon=10, num_samples=8, nthread=0, seed=3)
    eps = []
    zero = SimConfig(duration_s=0.2, realtime=True, latency="hold", delay_ms=0.0)
    for sim in (SimConfig(duration_s=0.2), zero):
        with DiabloMPC(cfg) as mpc:
            eps.append(
                run_episode(
                    DiabloPlant(None),
                    mpc,
                    ConstantGoal(np.array([0.3, 0.0])),
                    task=mpc.task,
                    sim=sim,
                )
            )
    np.testing.assert_array_equal(eps[0].pose, eps[1].pose)
    np.testing.assert_array_equal(eps[0].stage_cost, eps[1].stage_cost)


def test_the_pose_of_a_state_in_the_mpcs_terms_is_the_plants_there():
    from gcmpc.diablo.model import load_surrogate
    from gcmpc.loop import ModelPlant

    plant = DiabloPlant(None)
    plant.reset((1.0, -2.0, 0.7))
    assert plant.pose(plant.mpc_state()) == pytest.approx(plant.pose(), abs=1e-12)
    assert plant.pose() == pytest.approx((1.0, -2.0, 0.7), abs=1e-9)
    model = load_surrogate(None)
    mp = ModelPlant(model, pose_qpos=slice(0, 2))
    state = mp.mpc_state().copy()
    state[1:3] = (3.0, 4.0)  # qpos[0:2], after the state's time
    np.testing.assert_array_equal(mp.pose(state), [3.0, 4.0])
    np.testing.assert_array_equal(mp.pose(), model.key("stand").qpos[0:2])


@pytest.mark.parametrize("ms, late", [(13.0, True), (4.0, False)])
def test_in_lock_step_a_cycle_longer_than_the_period_counts_as_late(ms, late):
    now = [0.0]
    ep = run_episode(
        LabelledPlant(),
        Labelled(now, ms),
        Clocked(),
        task=ControllerConfig().task("flat"),
        sim=SimConfig(duration_s=0.06),
        clock=lambda: now[0],
    )
    # lock-step: every cycle runs its period whatever it took
    assert ep.metrics.cycles == 6 and ep.late.tolist() == [late] * 6
    assert ep.metrics.deadline_misses == (6 if late else 0)


class WarmedUp(Labelled):
    """:class:`Labelled` with a warm-up that records its calls and, as a real
    controller's first cycles do, spends time on the loop's clock."""

    def __init__(self, now: list, ms: float):
        super().__init__(now, ms)
        self.warmed = []  # (state, goals, cycles) of every warm_up call

    def warm_up(self, state, goals, *, cycles):
        self.warmed.append((np.array(state), np.array(goals), cycles))
        self.now[0] += 0.05 * cycles  # 50 ms a cycle: first-use costs


@pytest.mark.parametrize(
    "sim, warmed",
    [
        ({"realtime": True}, 20),  # measured delays: warmed up, 20 cycles
        ({"realtime": True, "warmup_cycles": 3}, 3),
        ({"realtime": True, "latency": "async"}, 20),
        ({"realtime": True, "warmup_cycles": 0}, None),
        ({"realtime": True, "delay_ms": 4.0}, None),  # a fixed delay: no clock
        ({}, None),  # lock-step
    ],
)
def test_a_real_time_run_warms_its_controller_up_before_the_clock_starts(sim, warmed):
    now = [0.0]
    controller = WarmedUp(now, 4.0)
    ep = run_episode(
        LabelledPlant(),
        controller,
        Clocked(),
        task=ControllerConfig().task("flat"),
        sim=SimConfig(duration_s=0.06, **sim),
        clock=lambda: now[0],
    )
    if warmed is None:
        assert controller.warmed == []
    else:
        ((state, goals, cycles),) = controller.warmed
        assert cycles == warmed
        # from the start state towards the goals of the run's start time
        np.testing.assert_array_equal(goals, Clocked().goals(0.0, None, H=5, dt=0.01))
        assert controller.goals[0].shape == goals.shape
    # the warm-up's time is before the clock: no command of the run is late
    assert ep.metrics.deadline_misses == 0 and not ep.late.any()
    assert ep.metrics.cycles == 6


def test_sim_warmup_cycles_must_be_a_whole_number_at_least_zero():
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="sim.warmup_cycles"):
            SimConfig(warmup_cycles=bad)
