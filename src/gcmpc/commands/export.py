"""``gcmpc export``: a value checkpoint as an ONNX model, for a controller outside
Python (e.g. a C++ MPPI on the robot's computer).

Writes ``OUT.onnx``: V(o, g) with the input and output normalisation inside the
graph; inputs ``obs`` (N, obs_dim) and ``goal`` (N, goal_dim), output ``value``
(N,) in cost units, N dynamic; float32 unless ``--float64``. The metadata (robot,
task, observation and goal layouts, goal ranges, horizon, gamma, model_dt,
control_period, the value clip [0, c_max / (1 - gamma)] where the checkpoint lets it
be computed) is stored in the model's ``metadata_props`` (JSON values) and in a JSON
sidecar ``OUT.json`` next to it. The clip is not applied in the graph: apply it in
the controller, as ``gcmpc.value_mpc.ValueMPC`` does. Needs ``pip install
"gcmpc[onnx]"``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="export a value checkpoint as an ONNX model (normalisation inside)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("value", type=Path, metavar="VALUE.npz", help="value checkpoint")
    p.add_argument(
        "--onnx",
        type=Path,
        required=True,
        metavar="OUT.onnx",
        help="ONNX file to write (the JSON sidecar goes next to it, as OUT.json)",
    )
    p.add_argument(
        "--float64",
        action="store_true",
        help="float64 inputs, weights and output (default float32)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def checkpoint_c_max(meta: Mapping[str, Any]) -> float | None:
    """The largest stage cost of the task a checkpoint was trained on, where its
    metadata tells it: a ``c_max`` field, or for the Diablo the cost weights in
    ``train_config.controller.cost`` (``gcmpc.diablo.cost.max_stage_cost``)."""
    if meta.get("c_max") is not None:
        return float(meta["c_max"])
    if meta.get("robot") != "diablo":
        return None
    cost = ((meta.get("train_config") or {}).get("controller") or {}).get("cost")
    if not isinstance(cost, Mapping):
        return None
    from gcmpc.config import from_dict
    from gcmpc.diablo.cost import CostConfig, max_stage_cost

    try:
        return float(max_stage_cost(from_dict(CostConfig, dict(cost))))
    except (ValueError, TypeError):
        return None


def run(args: argparse.Namespace) -> int:
    try:
        from gcmpc.value.onnx import export_onnx, require_onnx

        require_onnx()
    except ImportError as exc:
        print(f"gcmpc export: error: {exc}", file=sys.stderr)
        return 2
    from gcmpc.value import read_checkpoint

    _, meta = read_checkpoint(args.value)
    info = export_onnx(
        args.value,
        args.onnx,
        dtype="float64" if args.float64 else "float32",
        c_max=checkpoint_c_max(meta),
    )
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    md = info["metadata"]
    shapes = ", ".join(
        f"{k} ({', '.join(str(d) for d in v)})" for k, v in info["inputs"].items()
    )
    print(f"wrote {info['onnx']} ({md['dtype']}; inputs {shapes}; output value (N,))")
    print(f"wrote {info['json']} (metadata sidecar)")
    clip = md.get("value_clip")
    clip_s = f"clip V into [{clip[0]:g}, {clip[1]:g}]" if clip else "no clip range"
    print(
        f"{md.get('robot')} {md.get('task')}: goal {md.get('goal_layout')}, "
        f"horizon {md.get('horizon')}, gamma {md.get('gamma')}; {clip_s}"
    )
    return 0
