"""End-state targets in training: MPPI's rollout ends join the buffer, with targets
solved from them."""

from __future__ import annotations

import numpy as np
import pytest

import gcmpc.train as train_mod
from gcmpc.train import Trainer
from tests.test_train import tiny


def test_end_states_join_the_buffer_with_their_solved_targets(monkeypatch):
    cfg = tiny(episodes=1, episode_s=0.32, end_state_targets=3)
    tr = Trainer(cfg.make_task(), cfg)
    seen, solves = [], []
    add = tr.add_end_states

    def spy_add(mpc, info, episode):
        b = mpc.mppi.batch
        seen.append(
            (
                b.states[:, -1].copy(),
                np.asarray(info.sample_costs).copy(),
                b.goals[-1].copy(),
                b.controls[:, -1].copy(),
            )
        )
        return add(mpc, info, episode)

    real = train_mod.solve_target

    def spy_solve(mppi, state, goals, **kw):
        y = real(mppi, state, goals, **kw)
        solves.append((state.copy(), goals.copy(), kw["nominal"].copy(), y))
        return y

    monkeypatch.setattr(tr, "add_end_states", spy_add)
    monkeypatch.setattr(train_mod, "solve_target", spy_solve)
    row = tr.run_episode()
    # 32 cycles, an update point every 16 (2), 3 end states at each: 32 + 6 rows
    assert len(seen) == 2 and len(solves) == 6
    assert row["end_states"] == 6 and tr.buffer.size == 32 + 6
    H = cfg.controller.horizon
    for u, (ends, costs, goal, last) in enumerate(seen):
        rows = [16 + u * 19 + j for j in range(3)]  # after that cycle's own row
        calls = solves[3 * u : 3 * u + 3]
        # the first is the end of the cheapest rollout; all are rollout ends
        np.testing.assert_array_equal(calls[0][0], ends[np.argmin(costs)])
        picked = [int(np.flatnonzero((ends == c[0]).all(axis=1))[0]) for c in calls]
        assert len(set(picked)) == 3
        for r, p, (x, goals, nominal, y) in zip(rows, picked, calls, strict=True):
            np.testing.assert_array_equal(goals, np.tile(goal, (H + 1, 1)))
            # sampled around that rollout's last command, held
            np.testing.assert_array_equal(nominal, np.tile(last[p], (H, 1)))
            np.testing.assert_array_equal(tr.nominals[r], nominal)
            # the buffer row: that state, its goal, the solved target, its episode
            np.testing.assert_array_equal(tr.buffer.state[r], x)
            np.testing.assert_array_equal(tr.buffer.goal[r], goal)
            assert tr.buffer.target[r] == y and np.isfinite(y) and y > 0
            assert tr.row_episode[r] == 0
    tr.close()


def test_end_state_targets_are_validated():
    with pytest.raises(ValueError, match="end_state_targets must lie in"):
        tiny(end_state_targets=-1)
    with pytest.raises(ValueError, match="num_samples = 8"):
        tiny(end_state_targets=9)
