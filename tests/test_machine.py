"""The machine description written next to results (gcmpc.machine)."""

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from gcmpc.diablo.kinematics import nominal_surrogate_ctrl
from gcmpc.diablo.model import load_surrogate
from gcmpc.machine import (
    check_fifo_priority,
    fifo_scheduling,
    mujoco_timers,
    numpy_simd,
    pin_plan,
    rollout_pool,
    scheduling,
)
from gcmpc.mppi import MPPI, MPPIConfig


def _describe_in_child(env_extra: dict[str, str]) -> dict:
    env = {**os.environ, **env_extra}
    code = (
        "import json; from gcmpc.machine import describe; print(json.dumps(describe()))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def test_simd_targets_follow_what_numpy_was_told_to_use():
    found = numpy_simd()
    assert all(isinstance(f, str) for f in found)
    # Turning off every target NumPy found leaves only its baseline kernels, and the
    # description says so and names the variable that did it.
    off = " ".join(found)
    child = _describe_in_child({"NPY_DISABLE_CPU_FEATURES": off})
    assert child["numpy_simd"] == []
    assert child["env"]["NPY_DISABLE_CPU_FEATURES"] == off


def test_the_stolen_share_is_the_steal_ticks_over_all_ticks(tmp_path):
    from gcmpc.machine import CpuClock

    stat = tmp_path / "stat"
    # cpu user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 0 20 300 5 0 1 10 0 0\ncpu0 50 0 10 150 2 0 0 5 0 0\n")
    clock = CpuClock(str(stat))
    stat.write_text("cpu  160 0 30 330 5 0 1 30 0 0\ncpu0 80 0 15 165 2 0 0 15 0 0\n")
    # 20 of the 120 ticks since were stolen
    assert clock.share() == 20 / 120
    clock.start()  # nothing since
    assert clock.share() is None
    assert CpuClock(str(tmp_path / "missing")).share() is None
    stat.write_text("intr 1 2 3\n")
    assert CpuClock(str(stat)).share() is None


@pytest.fixture
def timers_back_on():
    yield
    mujoco_timers(True)


def _stepped(model, n=40):
    data = mujoco.MjData(model)
    data.ctrl[:] = nominal_surrogate_ctrl()
    mujoco.mj_step(model, data, nstep=n)
    return data


def test_mujoco_timers_off_count_no_time_and_leave_the_physics_alone(timers_back_on):
    model = load_surrogate(visual=False)
    assert mujoco_timers(True) is not None, "this MuJoCo's mjcb_time was not found"
    on = _stepped(model)
    assert mujoco_timers(False) is True
    off = _stepped(model)
    assert mujoco_timers() is False
    step = int(mujoco.mjtTimer.mjTIMER_STEP)
    assert on.timer[step].duration > 0 and off.timer[step].duration == 0
    assert on.timer[step].number == off.timer[step].number == 40
    np.testing.assert_array_equal(on.qpos, off.qpos)
    np.testing.assert_array_equal(on.qvel, off.qvel)
    assert mujoco_timers(True) is False and mujoco_timers() is True
    assert _stepped(model).timer[step].duration > 0


def test_building_mppi_turns_the_timers_off(timers_back_on):
    model = load_surrogate(visual=False)
    mujoco_timers(True)
    with MPPI(
        model,
        lambda b: np.zeros(b.controls.shape[:2]),
        config=MPPIConfig(num_samples=2, horizon=2, nthread=0),
    ):
        assert mujoco_timers() is False


def test_a_clock_of_the_users_own_is_kept(timers_back_on):
    ticks = iter(range(10**6))
    mujoco.set_mjcb_time(lambda: float(next(ticks)))
    try:
        assert mujoco_timers(False) is True
        data = _stepped(load_surrogate(visual=False), n=3)
        assert data.timer[int(mujoco.mjtTimer.mjTIMER_STEP)].duration > 0
    finally:
        mujoco.set_mjcb_time(None)  # the bindings' own clock again


class _Kernel:
    """The calling thread's scheduling class as the OS keeps it, for os's
    sched_* functions (no real class changes in the tests)."""

    def __init__(self, allowed: bool = True):
        self.policy, self.priority, self.allowed = os.SCHED_OTHER, 0, allowed
        self.calls = []

    def install(self, monkeypatch):
        monkeypatch.setattr(os, "sched_getscheduler", lambda pid: self.policy)
        monkeypatch.setattr(
            os, "sched_getparam", lambda pid: os.sched_param(self.priority)
        )
        monkeypatch.setattr(os, "sched_setscheduler", self.set)
        return self

    def set(self, pid, policy, param):
        self.calls.append((pid, policy, param.sched_priority))
        if not self.allowed:
            raise PermissionError(1, "Operation not permitted")
        self.policy, self.priority = policy, param.sched_priority


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")
def test_fifo_scheduling_sets_the_class_and_puts_the_one_before_back(monkeypatch):
    kernel = _Kernel().install(monkeypatch)
    assert scheduling() == "other"
    with fifo_scheduling(None):  # unset: nothing changes
        assert scheduling() == "other"
    assert kernel.calls == []
    with pytest.raises(RuntimeError, match="inside"):
        with fifo_scheduling(50):
            assert scheduling() == "fifo 50"
            raise RuntimeError("inside")
    assert scheduling() == "other"  # restored after an error too
    assert kernel.calls == [(0, os.SCHED_FIFO, 50), (0, os.SCHED_OTHER, 0)]


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")
def test_fifo_scheduling_without_the_permission_says_how_to_get_it(monkeypatch):
    _Kernel(allowed=False).install(monkeypatch)
    with pytest.raises(PermissionError, match="CAP_SYS_NICE") as err:
        with fifo_scheduling(20):
            pytest.fail("the block must not run")
    assert "ulimit -r 20" in str(err.value) and "leave" in str(err.value)
    assert scheduling() == "other"


@pytest.mark.parametrize("bad", [0, 100, -1, True, 1.5, "5"])
def test_a_fifo_priority_is_a_whole_number_from_1_to_99(bad):
    with pytest.raises(ValueError, match=r"whole number in \[1, 99\]"):
        check_fifo_priority("sched_priority", bad)
    assert check_fifo_priority("x", None) is None
    assert check_fifo_priority("x", 1) == 1 and check_fifo_priority("x", 99) == 99


@pytest.mark.parametrize(
    ("nthread", "cpus", "plan"),
    [
        (2, {0, 1}, [0, 1]),  # a thread for each CPU: one to each
        (3, {1, 0}, [0, 1, 0]),  # more threads than CPUs: in turn
        (2, {3, 5}, [3, 5]),  # the CPUs the process may use, not 0..n-1
        (1, {0, 1}, None),  # fewer threads than CPUs (episodes side by side)
        (0, {0, 1}, None),  # no pool threads (the calling thread runs them)
        (4, {2}, None),  # one CPU: nothing to choose
    ],
)
def test_the_pool_is_pinned_only_where_it_has_a_thread_for_every_cpu(
    nthread, cpus, plan
):
    assert pin_plan(nthread, cpus) == plan


def _pool_rollouts(pool, model, n=4, nstep=30):
    data = _stepped(model, n=5)
    state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    rng = np.random.default_rng(3)
    ctrl = nominal_surrogate_ctrl() + rng.normal(0.0, 0.5, (n, nstep, model.nu))
    datas = [mujoco.MjData(model) for _ in range(2)]
    out = np.empty((n, nstep, state.size))
    pool.rollout([model] * n, datas, np.tile(state, (n, 1)), ctrl, state=out)
    return out


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_rollout_pool_pins_its_own_new_threads_one_to_each_cpu(monkeypatch):
    """With a stand-in for the CPUs the process may use (two, whatever this
    machine has) and for the OS's pinning call: each of the pool's two new
    threads, and no thread there before, is pinned to a CPU of its own; the
    rollouts are those of a pool left to the OS, bit for bit."""
    model = load_surrogate(visual=False)
    plain, none = rollout_pool(2, pin=False)
    assert none == []
    calls = []
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(os, "sched_setaffinity", lambda t, c: calls.append((t, c)))
    before = {int(t) for t in os.listdir("/proc/self/task")}
    pool, pinned = rollout_pool(2, pin=True)
    after = {int(t) for t in os.listdir("/proc/self/task")}
    assert pinned == [0, 1]
    assert sorted(t for t, _ in calls) == sorted(after - before)
    assert len(after - before) == 2 and [c for _, c in calls] == [{0}, {1}]
    with plain, pool:
        np.testing.assert_array_equal(
            _pool_rollouts(pool, model), _pool_rollouts(plain, model)
        )
    calls.clear()
    _, pinned = rollout_pool(1, pin=True)  # fewer threads than CPUs: left alone
    assert pinned == [] and calls == []


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_a_pinned_pool_runs_each_thread_on_its_cpu_on_this_machine():
    """The real OS: where this machine lets the process use two CPUs or more, a
    pool of a thread for each is pinned and the OS says so for every thread;
    with one CPU, nothing is pinned."""
    cpus = sorted(os.sched_getaffinity(0))
    before = {int(t) for t in os.listdir("/proc/self/task")}
    pool, pinned = rollout_pool(len(cpus), pin=True)
    with pool:
        new = sorted({int(t) for t in os.listdir("/proc/self/task")} - before)
        if len(cpus) < 2:
            assert pinned == []
        else:
            assert pinned == cpus
            assert [os.sched_getaffinity(t) for t in new] == [{c} for c in cpus]
    assert os.sched_getaffinity(0) == set(cpus)  # the calling thread as it was


def test_mppi_pinned_or_not_plans_the_same():
    model = load_surrogate(visual=False)
    data = _stepped(model, n=5)
    state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    plans = []
    for pin in (True, False):
        cfg = MPPIConfig(num_samples=6, horizon=4, nthread=2, pin_threads=pin)
        with MPPI(model, lambda b: (b.controls**2).sum(-1), config=cfg) as m:
            m.step(state)
            plans.append(m.step(state)[1].plan)
    np.testing.assert_array_equal(plans[0], plans[1])
    with pytest.raises(ValueError, match="pin_threads must be true or false"):
        MPPIConfig(pin_threads="yes").validate()
