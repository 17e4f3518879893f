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
