"""``benchmarks/predict_scene.py``: the prediction on the MPC's own scene against
one on a model of its own, refreshed from the state it predicts from."""

from conftest import load_benchmark

import gcmpc.value_mpc as value_mpc

bench = load_benchmark("predict_scene")


def test_the_two_predictions_agree_and_the_wrapper_comes_off():
    predict = value_mpc.ValueMPC.predict
    slope = bench.one_task("slope", 0.2, 0)
    flat = bench.one_task("flat", 0.1, 0)
    assert value_mpc.ValueMPC.predict is predict
    # a prediction a cycle from the second on (the first has no plan to run)
    assert slope["predictions"] == 19 and flat["predictions"] == 9
    # on the field the planes of the last cycle and of this state: micrometres
    # apart (the robot starts at rest, where they are the same planes)
    assert slope["dq_max_um"] < 50.0
    # flat ground has no scene to refresh: the same model, the same numbers
    assert flat["dq_max_um"] == 0.0 and flat["dv_max"] == 0.0
    assert slope["own_ms"] > 0 and slope["refreshed_ms"] > 0
