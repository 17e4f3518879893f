"""``benchmarks/tail.py``'s solver variants change what they name and keep the rest
of the MPC model's flags."""

import mujoco
from conftest import load_benchmark

from gcmpc.diablo.controller import ControllerConfig

tail = load_benchmark("tail")

_D = mujoco.mjtDisableBit


def _flags(variant: str) -> int:
    return int(tail.VARIANTS[variant][0]["model_opt"]["disableflags"])


def test_flag_variants_differ_from_the_mpc_model_in_their_own_bit_only():
    model = ControllerConfig().task("flat").mpc_model(None, timestep=0.005)
    default = int(model.opt.disableflags)
    assert default & int(_D.mjDSBL_WARMSTART)  # the controller's default: cold
    changed = {
        "warmstart": int(_D.mjDSBL_WARMSTART),
        "islands": int(_D.mjDSBL_ISLAND),
        "no-limit": int(_D.mjDSBL_LIMIT),
        "lean": int(_D.mjDSBL_LIMIT | _D.mjDSBL_MIDPHASE),
    }
    for name, bits in changed.items():
        assert _flags(name) ^ default == bits, name
    # the default's own flags, as the controller sets them
    assert _flags("no-warmstart") == default
    assert _flags("no-island") == default
