"""Progress lines of long episode jobs when stderr is not a terminal."""

import io

from gcmpc.commands.progress import EpisodeProgress


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_count_reused_episodes_as_done_but_not_in_the_rate():
    out, clock = io.StringIO(), Clock()
    p = EpisodeProgress("reproduce", file=out, tty=False, clock=clock)
    p(4, 10)  # 4 episodes came from the cache
    clock.t = 60.0
    p(5, 10)
    clock.t = 120.0
    p(6, 10)
    p(6, 10)  # no news: no line
    lines = out.getvalue().splitlines()
    assert lines == [
        "reproduce: 10 episode(s), 4 already done",
        "reproduce: 5/10 episodes, 1.0 min elapsed, about 5.0 min left",
        "reproduce: 6/10 episodes, 2.0 min elapsed, about 4.0 min left",
    ]


def test_plain_lines_are_rate_limited_but_the_last_one_is_written():
    out, clock = io.StringIO(), Clock()
    p = EpisodeProgress("evaluate", file=out, tty=False, clock=clock, min_interval_s=60)
    p(0, 3)
    p.describe("MPC H=40")
    for k in (1, 2, 3):
        clock.t = 10.0 * k
        p(k, 3)
    lines = out.getvalue().splitlines()
    assert lines == [
        "evaluate: 3 episode(s), 0 already done",
        "evaluate: 1/3 episodes, 0.2 min elapsed, about 0.3 min left (MPC H=40)",
        "evaluate: 3/3 episodes, 0.5 min elapsed (MPC H=40)",
    ]


def test_disabled_writes_nothing():
    out = io.StringIO()
    p = EpisodeProgress("evaluate", file=out, tty=False, enabled=False)
    p(0, 2)
    p(2, 2)
    p.close()
    assert out.getvalue() == ""
