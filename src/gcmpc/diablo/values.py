"""The Diablo's value checkpoints: the shipped ones, and the one resolver from a
checkpoint to the controller it was trained with.

``gcmpc track``, ``gcmpc evaluate``, ``gcmpc reproduce`` and the experiments all go
through :func:`load_value` and :func:`trained_controller`, so one checkpoint runs
the same controller everywhere: the whole MPC configuration of its training run
(samples, temperature, noise, internal step, cost weights, ...) with its horizon,
and the value's run settings on top (fields measured better with this value after
training, stored in the checkpoint: ``gcmpc value --set``), except for what the
caller sets explicitly.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from importlib.resources import files
from pathlib import Path
from typing import Any

from gcmpc.config import from_dict, merge_tables
from gcmpc.diablo.controller import ControllerConfig
from gcmpc.evaluate import cached_value
from gcmpc.value import RUN_SETTINGS_KEY, NumpyValue, training_support

#: the values shipped in ``gcmpc/diablo/checkpoints/``
SHIPPED: tuple[str, ...] = ("flat", "slope_dr", "slope_nodr")
#: settings of a training run that belong to the run, not to the controller: its
#: seed, threads and time budget (training runs none), and the terminal goal slope
#: (trained on planes, where "goal" and "state" differ only by the heading error;
#: at a change of slope "state" measured better), which a checkpoint's controller
#: leaves at their defaults, for the run that uses it to set
RUN_KEYS = (
    "seed",
    "nthread",
    "time_budget",
    "budget_mode",
    "budget_batches",
    "budget_least",
    "budget_miss_rate",
    "terminal_alpha",
)


def shipped_value(name: str) -> Path | None:
    """``gcmpc/diablo/checkpoints/<name>.npz`` if the package ships it."""
    p = files("gcmpc.diablo") / "checkpoints" / f"{name}.npz"
    return Path(str(p)) if p.is_file() else None


def first_shipped(names: tuple[str, ...]) -> Path | None:
    """The first of ``names`` that the package ships, or None."""
    for name in names:
        p = shipped_value(name)
        if p is not None:
            return p
    return None


#: controller fields a value's run settings cannot hold: the run's seed and
#: threads, and what fixes the value's meaning (its horizon is the checkpoint's, its
#: internal step and control period the ones it learned the cost-to-go of)
NOT_RUN_SETTINGS = ("seed", "nthread", "horizon", "model_dt", "control_period")


def trained_controller(meta: dict[str, Any], **overrides: Any) -> ControllerConfig:
    """The controller a checkpoint runs with: its training run's MPC settings, at
    the checkpoint's horizon, with the value's run settings on top
    (:func:`run_settings`), then ``overrides`` (the run's seed, thread count, time
    budget and terminal goal slope, :data:`RUN_KEYS`, are left at their defaults
    unless the run settings or ``overrides`` set them)."""
    tc = dict(meta.get("train_config", {}).get("controller") or {})
    for key in RUN_KEYS:
        tc.pop(key, None)
    merge_tables(tc, copy.deepcopy(run_settings(meta)))
    cfg = from_dict(ControllerConfig, tc, where="checkpoint controller")
    if meta.get("horizon"):
        cfg = replace(cfg, horizon=int(meta["horizon"]))
    return replace(cfg, **overrides) if overrides else cfg


def run_settings(meta: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's run settings: controller fields measured better with this
    value than those it was trained with (its MPPI temperature, say), stored with
    it by :func:`set_run_settings` so that every command runs it so; {} if none."""
    table = meta.get(RUN_SETTINGS_KEY) or {}
    if not isinstance(table, dict):
        raise ValueError(
            f"checkpoint {RUN_SETTINGS_KEY} is {table!r}, not a table of controller "
            "fields; rewrite it with gcmpc value --set"
        )
    return table


def set_run_settings(
    path: str | os.PathLike,
    settings: dict[str, Any],
    *,
    unset: Sequence[str] = (),
    out: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Store run settings with a value checkpoint (``gcmpc value --set``), merged
    into those it holds, ``unset`` (top-level field names) removed first; written
    atomically to ``out``, or in place. Returns the new run settings.

    The settings are controller fields (``{"temperature": 20.0}``, ``{"cost":
    {"w_v": 2.0}}``), checked as a ``[controller]`` table is; the fields of
    :data:`NOT_RUN_SETTINGS` are refused.
    """
    from gcmpc.value import read_checkpoint, update_metadata

    bound = sorted(set(settings) & set(NOT_RUN_SETTINGS))
    if bound:
        raise ValueError(
            f"{bound} cannot be a value's run setting: the seed and threads belong "
            "to a run, and the horizon, internal step and control period to what "
            "the value learned (set them for one run with gcmpc track --config)"
        )
    from_dict(ControllerConfig, settings, where="run settings")  # names and types
    _, meta = read_checkpoint(path, expect={"robot": "diablo"})
    table = copy.deepcopy(run_settings(meta))
    unknown = sorted(set(unset) - set(table))
    if unknown:
        raise ValueError(
            f"cannot unset {unknown}: the checkpoint's run settings are "
            f"{sorted(table) or 'none'}"
        )
    for key in unset:
        table.pop(key)
    merge_tables(table, copy.deepcopy(settings))
    # the one check: the controller this checkpoint will run with is valid; the
    # settings are stored as it holds them (a TOML 20 as the float 20.0)
    ran = asdict(trained_controller({**meta, RUN_SETTINGS_KEY: table}))
    table = _as_held(table, ran)
    update_metadata(path, {RUN_SETTINGS_KEY: table or None}, out=out)
    return table


def _as_held(table: dict[str, Any], held: dict[str, Any]) -> dict[str, Any]:
    """``table``'s keys with the values of ``held`` (nested alike)."""
    return {
        k: _as_held(v, held[k]) if isinstance(v, dict) else held[k]
        for k, v in table.items()
    }


@dataclass(frozen=True)
class TrainedValue:
    """A loaded Diablo value: the NumPy forward, its metadata, the controller it
    was trained with and the task it is for."""

    path: Path
    #: the forward pass, or a tuple of them for an ensemble
    value: NumpyValue | tuple[NumpyValue, ...]
    meta: dict[str, Any]
    controller: ControllerConfig

    @property
    def spec(self) -> str:
        """The checkpoint path, or an ensemble's paths joined by commas (what
        ``--value`` takes back)."""
        return ",".join(self.meta.get("ensemble") or [str(self.path)])

    @property
    def kind(self) -> str:
        """The task it was trained on: "flat" or "slope"."""
        return str(self.meta["task"])

    @property
    def goal_dim(self) -> int:
        return len(self.meta["goal_layout"])

    @property
    def support(self) -> dict | None:
        """Mean and std of the observations it was trained on (``obs_support``;
        None for checkpoints written before training kept them)."""
        return training_support(self.meta)


def load_value(
    path: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    kind: str | None = None,
    max_batch: int = 64,
) -> TrainedValue:
    """Load a Diablo value checkpoint (torch is not imported; once per process and
    file version, :func:`gcmpc.evaluate.cached_value`), or an ensemble of them.

    Args:
        path: the ``.npz`` of ``gcmpc train`` (``<run>/value.npz``); several, as a
            sequence or comma-separated (``a.npz,b.npz``), are an ensemble whose
            terminal cost is mean + ``controller.ensemble_kappa`` x std over the
            members: checkpoints with one task, observation, goal, horizon and
            training controller (training seeds of one config, say); the first
            member's metadata and controller, its run settings included, stand
            for all.
        kind: the task it must be for ("flat" or "slope"); a checkpoint of another
            task is refused with an error that says which task it is for.
        max_batch: the most rollouts the forward pass evaluates at once.
    """
    paths = value_paths(path)
    members = [_load_one(p, kind=kind, max_batch=max_batch) for p in paths]
    first = members[0]
    if len(members) == 1:
        return first
    for other in members[1:]:
        for key in ("task", "obs_layout", "goal_layout", "horizon"):
            if first.meta.get(key) != other.meta.get(key):
                raise ValueError(
                    f"value ensemble: {other.path} has {key} "
                    f"{other.meta.get(key)!r}, {first.path} {first.meta.get(key)!r}; "
                    "an ensemble's members must share the task, observation, "
                    "goals, horizon and controller"
                )
        # (their runs' seeds, threads and budgets are not the controller's, nor
        # are their run settings: the first member's stand for the ensemble)
        mine, theirs = (asdict(_as_trained(m.meta)) for m in (first, other))
        differ = [k for k in mine if mine[k] != theirs.get(k)]
        if differ:
            said = ", ".join(f"{k} {theirs.get(k)!r} vs {mine[k]!r}" for k in differ)
            raise ValueError(
                f"value ensemble: {other.path} was trained with another controller "
                f"than {first.path} ({said}); an ensemble's members must share the "
                "task, observation, goals, horizon and controller"
            )
    return TrainedValue(
        path=first.path,
        value=tuple(m.value for m in members),
        meta={**first.meta, "ensemble": [str(p) for p in paths]},
        controller=first.controller,
    )


def _as_trained(meta: dict[str, Any]) -> ControllerConfig:
    """The controller of a checkpoint's training run, without its run settings."""
    return trained_controller({k: v for k, v in meta.items() if k != RUN_SETTINGS_KEY})


def value_paths(spec: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Path]:
    """The checkpoint paths of a value spec: one path, several comma-separated, or
    a sequence of paths."""
    if isinstance(spec, (str, os.PathLike)):
        parts = [p.strip() for p in os.fspath(spec).split(",")]
    else:
        parts = [os.fspath(p) for p in spec]
    if not parts or any(not p for p in parts):
        raise ValueError(
            f"value {spec!r}: give a checkpoint path, or several separated by commas"
        )
    return [Path(p) for p in parts]


def value_label(spec: str | os.PathLike | Sequence[str | os.PathLike]) -> str:
    """A value spec's name in titles and tables: its file name, an ensemble's
    joined by +."""
    return "+".join(p.name for p in value_paths(spec))


def _load_one(path: Path, *, kind: str | None, max_batch: int) -> TrainedValue:
    expect = {"robot": "diablo"}
    if kind is not None:
        expect["task"] = kind
    value, meta = cached_value(path, expect=expect, max_batch=max_batch)
    controller = trained_controller(meta)
    sees = list(controller.task(str(meta["task"])).obs_names)
    if list(meta["obs_layout"]) != sees:
        raise ValueError(
            f"value checkpoint {path}: its observation {meta['obs_layout']} is not "
            f"what its controller (obs_yaw = {controller.obs_yaw!r}) gives, {sees}; "
            "the checkpoint's metadata is inconsistent: retrain it with gcmpc train"
        )
    return TrainedValue(path=Path(path), value=value, meta=meta, controller=controller)


def eval_spec(
    kind: str, controller: ControllerConfig, *, slope_goal: str = "plane", **kwargs: Any
):
    """A grid evaluation (:class:`gcmpc.evaluate.EvalSpec`) of the Diablo task
    ``kind`` under ``controller`` (whose cost and terminal-goal settings make the
    task), the goals' alpha given as ``slope_goal`` says (the value's training
    form: :class:`gcmpc.diablo.task.DiabloTask`)."""
    from gcmpc.evaluate import EvalSpec

    task = controller.task(kind, slope_goal=slope_goal)
    return EvalSpec(task=task, controller=controller, **kwargs)


def slope_goal_of(meta: dict[str, Any]) -> str:
    """How a checkpoint's training run gave alpha ("plane" for runs before the
    setting existed)."""
    return str((meta.get("train_config") or {}).get("slope_goal") or "plane")


def spec_from_checkpoint(
    path: str | os.PathLike,
    *,
    task: str | None = None,
    horizon: int | None = None,
    num_samples: int | None = None,
    **kwargs: Any,
):
    """The grid evaluation of a value checkpoint: its task and the controller it was
    trained with (:func:`trained_controller`), at ``horizon`` and ``num_samples``
    when given."""
    trained = load_value(path, kind=None)
    if task is not None and task != trained.kind:
        raise ValueError(
            f"checkpoint {path} was trained for task {trained.kind!r}; evaluate it "
            f"with --task {trained.kind} or pass a {task} checkpoint"
        )
    overrides: dict[str, Any] = {}
    if horizon is not None:
        overrides["horizon"] = int(horizon)
    if num_samples is not None:
        overrides["num_samples"] = int(num_samples)
    ccfg = replace(trained.controller, **overrides) if overrides else trained.controller
    return eval_spec(
        trained.kind,
        ccfg,
        slope_goal=slope_goal_of(trained.meta),
        value_path=str(path),
        **kwargs,
    )
