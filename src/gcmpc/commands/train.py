"""``gcmpc train``: learn the goal-conditioned terminal value (paper Algorithm 1).

Writes into ``--out`` (default ``runs/train-<task>-H<horizon>``):

- ``config.toml``        the resolved config (a valid ``--config`` file);
- ``train_log.jsonl``    one JSON object per episode: episode, goal, reward
  (= minus the cumulative cost, falls charged the maximum stage cost for the rest
  of the episode), fell, length_s, loss (mean over the episode's updates), updates,
  updates_total, buffer, skipped_entries, wall_s, update_wall_s, mpc_wall_s
  (in the MPC's act), plant_wall_s (simulating the plant);
- ``learning_curve.png`` reward per episode and its rolling mean;
- ``value.npz``          the value checkpoint (``gcmpc.value.load_checkpoint``);
- ``training_state.pt``  net, optimiser, replay buffer, episode count, generator
  states and the log: what ``--resume`` continues from;
- ``eval_log.jsonl``     grid evaluations every ``--eval-every`` episodes;
- ``tensorboard/``       with ``--tensorboard``: per-episode scalars (reward,
  loss, falls so far, length, wall times, buffer size) under ``train/``, step = the
  episode; a resumed run continues the same curves. Writing them needs ``pip
  install "gcmpc[tensorboard]"``; view them with ``tensorboard --logdir runs/``
  (the ``tensorboard`` package).

All of it is rewritten atomically after every episode, so a killed or interrupted
run loses at most the episode in progress. Settings come from the defaults, then
the run directory's ``config.toml`` (with ``--resume``) or ``--config``, then the
flags given. A resumed run must match the saved settings except for the number of
episodes and the periodic evaluation.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from gcmpc.config import load_config
from gcmpc.diablo.task import START_HEADINGS
from gcmpc.diablo.training import RECIPES


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the goal-conditioned terminal value (Algorithm 1)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", choices=("flat", "slope"), default=None)
    p.add_argument(
        "--recipe",
        choices=RECIPES,
        default="shipped",
        help="how a run without --config trains: as the shipped values were "
        "(default; on slopes goal alpha along the heading and o without the world "
        "yaw) or in the paper's form",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="MPC horizon in control steps (default: 40 flat, 46 slope)",
    )
    p.add_argument("--episodes", type=int, default=None, help="default 150")
    p.add_argument(
        "--episode-s", type=float, default=None, help="longest episode (s), default 10"
    )
    p.add_argument(
        "--samples", type=int, default=None, help="MPPI rollouts K (default 30)"
    )
    p.add_argument(
        "--dr",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="bumpy plant ground (domain randomisation); default off",
    )
    p.add_argument(
        "--targets",
        choices=("acting", "resolve"),
        default=None,
        help="value targets: cost found while acting (default) or re-solved by "
        "MPPI with the current V",
    )
    p.add_argument(
        "--resolve-states",
        type=int,
        default=None,
        help="entries re-solved per update with --targets resolve (default 32)",
    )
    p.add_argument(
        "--end-state-targets",
        type=int,
        default=None,
        help="MPPI rollout end states buffered per update, each with a target "
        "solved from it (default 0: none, the paper's form)",
    )
    p.add_argument(
        "--spin-kick",
        type=float,
        default=None,
        help="largest spin kick of the plant's yaw rate in training episodes, "
        "rad/s (default 0: none)",
    )
    p.add_argument(
        "--flat-share",
        type=float,
        default=None,
        help="slope task: share of training episodes on flat ground, 0..1 "
        "(default 0: alpha uniform in its range, the paper's form)",
    )
    p.add_argument(
        "--field-share",
        type=float,
        default=None,
        help="slope task: share of training episodes on rolling ground (a random "
        "sloped field; needs the heading goal slope of the shipped recipe), 0..1 "
        "(default: the recipe's, 0.5 for the shipped slope recipe, "
        "gcmpc.diablo.training.SHIPPED_FIELD_SHARE; 0: planes, the paper's form)",
    )
    p.add_argument(
        "--start-heading",
        choices=START_HEADINGS,
        default=None,
        help="where training episodes start facing: zero (+x, the default and the "
        "paper's form) or random (uniform over the circle)",
    )
    p.add_argument(
        "--buffer-size",
        type=int,
        default=None,
        help="replay buffer capacity in entries, one per control cycle (default: "
        "slope 30000, the last 30 episodes of 10 s; flat and --recipe paper "
        "3000, the paper's)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="grid evaluation every N episodes into eval_log.jsonl (default 0: off)",
    )
    p.add_argument("--seed", type=int, default=None, help="default 0")
    p.add_argument("--config", type=Path, default=None, help="TOML config file")
    p.add_argument("--out", type=Path, default=None, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--tensorboard",
        action="store_true",
        help="log per-episode scalars to <out>/tensorboard/ (needs tensorboardX: "
        'pip install "gcmpc[tensorboard]")',
    )
    p.set_defaults(func=run)


def resolve_config(args: argparse.Namespace):
    """Defaults <- run dir config (--resume) or --config <- flags."""
    from gcmpc.diablo.training import DiabloTrainConfig as TrainConfig
    from gcmpc.diablo.training import train_recipe
    from gcmpc.rundir import CONFIG_FILE

    if args.config is not None:
        cfg = load_config(TrainConfig, args.config)
    elif args.resume and args.out is not None and (args.out / CONFIG_FILE).is_file():
        cfg = load_config(TrainConfig, args.out / CONFIG_FILE)
    else:
        if args.task is None:
            raise ValueError("--task flat|slope is required (or --config/--resume)")
        cfg = train_recipe(args.task, args.recipe)
    top = {
        "task": args.task,
        "episodes": args.episodes,
        "episode_s": args.episode_s,
        "dr": args.dr,
        "targets": args.targets,
        "resolve_states": args.resolve_states,
        "end_state_targets": args.end_state_targets,
        "spin_kick": args.spin_kick,
        "flat_share": args.flat_share,
        "field_share": args.field_share,
        "start_heading": args.start_heading,
        "buffer_size": args.buffer_size,
        "eval_every": args.eval_every,
        "seed": args.seed,
    }
    cfg = replace(cfg, **{k: v for k, v in top.items() if v is not None})
    ctrl = {"horizon": args.horizon, "num_samples": args.samples}
    ctrl = {k: v for k, v in ctrl.items() if v is not None}
    if ctrl:
        cfg = replace(cfg, controller=replace(cfg.controller, **ctrl))
    return cfg


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from gcmpc.rundir import STATE_FILE, ConfigConflictError, sigterm_interrupts
    from gcmpc.train import time_report, train
    from gcmpc.value import load_training_state

    cfg = resolve_config(args)
    out = args.out or Path("runs") / f"train-{cfg.task}-H{cfg.controller.horizon}"
    tb = None
    if args.tensorboard:
        from gcmpc.rundir import TensorBoardLog

        try:
            tb = TensorBoardLog(out)
        except ImportError as exc:
            print(f"gcmpc train: error: {exc}", file=sys.stderr)
            return 2
    # a 2 x 100 MLP gains nothing from threads, which would only compete with the
    # rollout pool; one thread also keeps the updates reproducible across machines
    torch.set_num_threads(1)

    n_cyc = cfg.cycles_per_episode
    bar = tqdm(
        total=cfg.episodes * n_cyc,
        unit="cycle",
        disable=args.no_progress,
        dynamic_ncols=True,
    )
    state = {"cycle": 0, "falls": 0, "episode": 0}

    def on_cycle(k, plant):
        bar.update(1)
        state["cycle"] += 1

    def on_episode(row):
        # episodes that fell end early: move the bar to the episode's end
        bar.update(n_cyc - state["cycle"])
        state["cycle"] = 0
        state["falls"] += int(row["fell"])
        state["episode"] = row["episode"] + 1
        loss = row["loss"]
        bar.set_postfix(
            ep=row["episode"],
            reward=f"{row['reward']:.0f}",
            loss="-" if loss is None else f"{loss:.3g}",
            falls=state["falls"],
        )
        if tb is not None:
            tb(row)

    if args.resume:
        if (out / STATE_FILE).is_file():
            done = int(load_training_state(out / STATE_FILE)["episode"])
            bar.update(min(done, cfg.episodes) * n_cyc)
            state["episode"] = done
    try:
        t_start = time.perf_counter()
        # `kill` (SIGTERM) stops like Ctrl-C: the state of the last finished
        # episode stays on disk (saves are never cut in half) and --resume goes on
        with sigterm_interrupts():
            trainer = train(
                cfg.make_task(),
                cfg,
                out,
                resume=args.resume,
                on_cycle=on_cycle,
                on_episode=on_episode,
            )
    except KeyboardInterrupt:
        bar.close()
        done = 0
        if (out / STATE_FILE).is_file():
            done = int(load_training_state(out / STATE_FILE)["episode"])
        print(
            f"gcmpc train: interrupted; {out} holds the state as of the last finished "
            f"episode ({done} done); continue with: gcmpc train --resume --out {out}",
            file=sys.stderr,
        )
        return 130
    except ConfigConflictError as exc:
        bar.close()
        raise ValueError(
            f"refusing to resume {out}: {exc}; resume with the saved settings "
            f"(see {out / 'config.toml'}) or choose another --out"
        ) from exc
    except ValueError:
        bar.close()
        raise
    finally:
        if tb is not None:
            tb.close()
    bar.close()
    log = trainer.log
    falls = sum(r["fell"] for r in log)
    print(
        f"{len(log)} episodes ({falls} falls), {trainer.trainer.updates} updates; "
        f"last reward {log[-1]['reward']:.1f}"
        if log
        else "no episodes run"
    )
    print(f"value checkpoint: {out / 'value.npz'}; log: {out / 'train_log.jsonl'}")
    print(time_report(trainer.timing, time.perf_counter() - t_start))
    return 0
