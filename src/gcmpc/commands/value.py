"""``gcmpc value``: what a value checkpoint is, and the run settings it carries.

``gcmpc value VALUE`` prints what the checkpoint was trained for (task,
observation, goals and their ranges, horizon, internal step, episodes) and the
controller every command runs it with: its training run's MPC settings, with the
value's run settings on top.

``--set FIELD=VALUE`` (repeatable; VALUE in TOML, FIELD dotted for the cost
weights: ``cost.w_v=2``) stores a run setting in the checkpoint: a controller field
measured better with this value than the one it was trained with, its MPPI
temperature say. ``gcmpc track``, ``evaluate``, ``reproduce`` and the experiments
then run the value so; a flag or a ``--config`` of a run still wins. ``--unset
FIELD`` removes one. The file is rewritten atomically, its weights unchanged
(``--out`` writes a copy instead). The seed, threads, horizon, internal step and
control period cannot be run settings (``gcmpc.diablo.values.NOT_RUN_SETTINGS``).

    gcmpc value slope_dr
    gcmpc value runs/my-run/value.npz --set temperature=20
    gcmpc value runs/my-run/value.npz --unset temperature --json
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "value",
        help="show a value checkpoint and store its run settings",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "value",
        metavar="VALUE",
        help="a checkpoint path, or a shipped value's name (flat, slope_dr, "
        "slope_nodr; shown only: give the path to change it)",
    )
    p.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="store a run setting (a controller field; VALUE in TOML)",
    )
    p.add_argument(
        "--unset",
        action="append",
        default=[],
        metavar="FIELD",
        help="remove a run setting",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="OUT.npz",
        help="write the changed checkpoint here instead of in place",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _resolve(spec: str) -> tuple[Path, bool]:
    """(path, whether ``spec`` named a shipped value)."""
    from gcmpc.diablo.values import SHIPPED, shipped_value

    if spec in SHIPPED and not Path(spec).exists():
        path = shipped_value(spec)
        if path is None:
            raise FileNotFoundError(f"this gcmpc does not ship the value {spec!r}")
        return path, True
    return Path(spec), False


def describe(path: Path) -> dict[str, Any]:
    """What ``gcmpc value`` prints of a checkpoint, as one dict."""
    from gcmpc.diablo.values import load_value, run_settings, trained_controller
    from gcmpc.value import RUN_SETTINGS_KEY, value_digest

    trained = load_value(path)
    meta = trained.meta
    plain = {k: v for k, v in meta.items() if k != RUN_SETTINGS_KEY}
    trained_on = meta.get("train_config") or {}
    return {
        "path": str(path),
        "value_sha256": value_digest(path),
        "task": trained.kind,
        "obs_layout": list(meta["obs_layout"]),
        "goal_layout": list(meta["goal_layout"]),
        "goal_ranges": meta.get("goal_ranges"),
        "horizon": meta.get("horizon"),
        "model_dt": meta.get("model_dt"),
        "control_period": meta.get("control_period"),
        "gamma": meta.get("gamma"),
        "hidden": meta.get("hidden"),
        "episodes_trained": meta.get("episodes_trained"),
        "domain_randomisation": meta.get("dr"),
        # the training episodes' ground besides planes (DiabloTask's shares)
        "flat_share": float(trained_on.get("flat_share", 0.0)),
        "field_share": float(trained_on.get("field_share", 0.0)),
        "package_version": meta.get("package_version"),
        "run_settings": run_settings(meta),
        "controller": asdict(trained.controller),
        "trained_controller": asdict(trained_controller(plain)),
    }


def _text(d: dict[str, Any]) -> str:
    from gcmpc.config import dotted

    ms = 1e3
    ranges = ", ".join(
        f"{n} [{lo:g}, {hi:g}]"
        for n, (lo, hi) in zip(d["goal_layout"], d["goal_ranges"] or [], strict=False)
    )
    lines = [
        f"{d['path']} (value sha256 {d['value_sha256'][:12]})",
        f"  task {d['task']}; observation {len(d['obs_layout'])} numbers; goals "
        f"{ranges}",
        f"  horizon {d['horizon']} knots of {d['control_period'] * ms:g} ms"
        + (
            f" ({rt} in real time)"
            if (rt := d["controller"].get("realtime_horizon"))
            else ""
        )
        + f"; internal step {d['model_dt'] * ms:g} ms; gamma {d['gamma']}; hidden "
        f"{d['hidden']}; {d['episodes_trained']} episodes"
        + ("; domain randomisation" if d["domain_randomisation"] else "")
        + "".join(
            f"; {d[k]:.0%} of episodes on {ground}"
            for k, ground in (("field_share", "rolling ground"), ("flat_share", "flat"))
            if d[k]
        ),
    ]
    run = dotted(d["run_settings"])
    if run:
        trained = dotted(d["trained_controller"])
        said = ", ".join(
            f"{k} = {v!r} (trained with {trained.get(k)!r})" for k, v in run.items()
        )
        lines.append(f"  run settings: {said}")
    else:
        lines.append("  run settings: none (runs as trained)")
    c = d["controller"]
    lines.append(
        f"  controller: {c['num_samples']} samples, temperature {c['temperature']:g}, "
        f"noise knots {c['noise_knots']}"
        + (" (mirrored pairs)" if c.get("antithetic") else "")
        + f", terminal alpha {c['terminal_alpha']}, "
        f"MPC ground {c['mpc_ground']}" + _support_said(c)
    )
    return "\n".join(lines)


def _support_said(c: dict) -> str:
    """The controller line's words for the support guard, empty where it is off."""
    if not c.get("support_z"):
        return ""
    width = c.get("support_width") or 0
    bound = f"soft, width {width:g}" if width else "hard"
    return f", support guard z {c['support_z']:g} ({bound})"


def run(args: argparse.Namespace) -> int:
    from gcmpc.config import parse_settings
    from gcmpc.diablo.values import set_run_settings

    path, shipped = _resolve(args.value)
    changing = bool(args.settings or args.unset)
    if args.out is not None and not changing:
        raise ValueError("--out writes a changed checkpoint: give --set or --unset")
    if changing:
        if shipped and args.out is None:
            raise ValueError(
                f"{args.value!r} names the shipped value {path}; give its path to "
                "change it in place, or --out OUT.npz for a copy"
            )
        set_run_settings(
            path, parse_settings(args.settings), unset=args.unset, out=args.out
        )
        path = args.out if args.out is not None else path
    d = describe(path)
    print(json.dumps(d, indent=2) if args.json else _text(d))
    return 0
