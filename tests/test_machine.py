"""The machine description written next to results (gcmpc.machine)."""

import json
import os
import subprocess
import sys

from gcmpc.machine import numpy_simd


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
