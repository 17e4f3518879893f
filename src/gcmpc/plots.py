"""Figures of tracking runs (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gcmpc.config import atomic_write_bytes  # noqa: E402


def _extent(pose: np.ndarray, ref: np.ndarray, margin: float = 0.6):
    pts = np.concatenate([pose[:, :2], ref[:, :2]]) if len(ref) else pose[:, :2]
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        pts = np.zeros((1, 2))
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    # keep the aspect ratio readable for straight runs
    span = hi - lo
    for i in range(2):
        if span[i] < 0.3 * span[1 - i]:
            mid = 0.5 * (lo[i] + hi[i])
            lo[i], hi[i] = mid - 0.15 * span[1 - i], mid + 0.15 * span[1 - i]
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def track_figure(
    episode,
    *,
    terrain=None,
    reference=None,
    control_period_ms: float = 10.0,
    title: str = "",
):
    """The three-panel tracking figure.

    Panels: (1) the base's path and the reference over the terrain height map
    (``terrain.height`` on a grid), (2) goal vs actual forward speed and yaw rate,
    (3) per-cycle compute time against the control period.

    Args:
        episode: a :class:`gcmpc.loop.Episode`.
        terrain: the :class:`gcmpc.diablo.terrain.Terrain` (None: flat, no map).
        reference: the reference, drawn over the whole episode if given
            (otherwise the per-cycle reference samples of the episode).
        control_period_ms: the deadline line of panel 3.
        title: figure title.

    Returns:
        The matplotlib Figure.
    """
    t, pose = episode.t, episode.pose
    n = len(pose)
    ref = episode.ref
    if reference is not None:
        dur = float(episode.metrics.duration_s)
        tr = np.linspace(0.0, dur, max(200, int(dur * 50)))
        rx, ry = reference.at(tr)[:2]
        ref_full = np.stack([rx, ry], axis=-1)
    else:
        ref_full = ref[:, :2]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), constrained_layout=True)

    # (1) path over the terrain map
    ax = axes[0]
    x0, x1, y0, y1 = _extent(pose, ref_full)
    if terrain is not None:
        gx = np.linspace(x0, x1, 200)
        gy = np.linspace(y0, y1, 200)
        X, Y = np.meshgrid(gx, gy)
        Z = np.asarray(terrain.height(X, Y))
        if np.ptp(Z) > 1e-9:
            im = ax.imshow(
                Z,
                origin="lower",
                extent=(x0, x1, y0, y1),
                cmap="terrain",
                aspect="equal",
                alpha=0.8,
            )
            fig.colorbar(im, ax=ax, shrink=0.8, label="ground height (m)")
    ax.plot(ref_full[:, 0], ref_full[:, 1], "k--", lw=1.2, label="reference")
    ax.plot(pose[:, 0], pose[:, 1], "C3", lw=1.8, label="base")
    ax.plot(pose[:1, 0], pose[:1, 1], "o", color="C3", ms=5)
    if episode.metrics.fell:
        ax.plot(pose[-1:, 0], pose[-1:, 1], "x", color="k", ms=9, mew=2, label="fell")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    m = episode.metrics
    ax.set_title(f"path: RMS error {m.rms_error_m:.3f} m, max {m.max_error_m:.3f} m")
    ax.legend(loc="best", fontsize=8)

    # (2) goals vs actual velocities
    ax = axes[1]
    g, a = episode.goals[:n], episode.actual[:n]
    if len(g):
        ax.plot(t, g[:, 0], "C0--", lw=1.2, label="v goal (m/s)")
        ax.plot(t, a[:, 0], "C0", lw=1.2, label="v")
        ax.plot(t, g[:, 1], "C1--", lw=1.2, label="w goal (rad/s)")
        ax.plot(t, a[:, 1], "C1", lw=1.2, label="w")
    ax.set_xlabel("t (s)")
    ax.set_title("goals vs actual")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)

    # (3) compute time
    ax = axes[2]
    c = episode.compute_ms[:n]
    ax.plot(t[: len(c)], c, "C2", lw=0.8, label="control cycle")
    ax.axhline(control_period_ms, color="r", ls="--", lw=1.2, label="10 ms cycle")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("compute (ms)")
    cm = m.compute_ms
    ax.set_title(
        f"compute: p50 {cm['p50']:.1f}, p99 {cm['p99']:.1f}, max {cm['max']:.1f} ms"
    )
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG atomically and close it."""
    import io

    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def bench_figure(
    results: list[dict], traces: dict[str, dict], *, tail_target: float | None = None
):
    """``gcmpc bench mppi --out``'s figure: per setting (one row each), its timed
    cycles in order and their distribution.

    Left: each cycle's ``MPPI.step`` time, its bare physics and, where timed,
    the unchanging batch beside it (``--fixed-work``), with the step's p50 and
    p99 and ``tail_target`` x its p50 (None: no such line); the cycles before
    a tip-over of the bench's copy shaded. Right: the share of cycles at or
    under each time (empirical CDF).

    Args:
        results: the bench's per-setting result dicts (``p50_ms``, ``p99_ms``, ...).
        traces: setting -> its per-cycle arrays (``step_ms``, ``physics_ms``,
            ``tipping``, optionally ``fixed_work_ms``).

    Returns:
        The matplotlib Figure.
    """
    rows = [r for r in results if r["setting"] in traces]
    fig, axes = plt.subplots(
        len(rows),
        2,
        figsize=(14, 3.2 * len(rows)),
        squeeze=False,
        constrained_layout=True,
        gridspec_kw={"width_ratios": (2.2, 1)},
    )
    series = (
        ("step_ms", "MPPI.step", "C0"),
        ("physics_ms", "bare physics", "C2"),
        ("fixed_work_ms", "the same work each cycle", "C1"),
    )
    for (ax, cdf), r in zip(axes, rows, strict=True):
        tr = traces[r["setting"]]
        n = np.arange(len(tr["step_ms"]))
        tipping = np.asarray(tr["tipping"], bool)
        if tipping.any():
            ax.fill_between(
                n,
                0,
                1,
                where=tipping,
                transform=ax.get_xaxis_transform(),
                color="0.85",
                step="mid",
                label="before a tip-over",
            )
        for key, label, color in series:
            if key not in tr:
                continue
            x = np.asarray(tr[key])
            ax.plot(n, x, color=color, lw=0.6, label=label)
            q = np.sort(x)
            cdf.plot(q, (np.arange(len(q)) + 1) / len(q), color=color, label=label)
        p50, p99 = r["p50_ms"], r["p99_ms"]
        for a in (ax, cdf):
            line = a.axhline if a is ax else a.axvline
            line(p50, color="k", lw=0.8, ls=":", label=f"p50 {p50:.2f} ms")
            line(p99, color="k", lw=0.8, ls="--", label=f"p99 {p99:.2f} ms")
            if tail_target is not None:
                line(
                    tail_target * p50,
                    color="r",
                    lw=0.8,
                    ls="--",
                    label=f"{tail_target} x p50",
                )
            a.grid(alpha=0.3)
        ax.set_xlabel("timed cycle")
        ax.set_ylabel("ms")
        ax.set_ylim(bottom=0)
        ax.set_title(
            f"{r['setting']}: p50 {p50:.2f} ms, p99 {p99:.2f} ms "
            f"({p99 / p50:.2f} x p50), {r['mj_steps_per_cycle']} steps a cycle"
        )
        ax.legend(loc="upper right", fontsize=7, ncol=3)
        cdf.set_xlabel("ms")
        cdf.set_ylabel("share of cycles")
        cdf.set_ylim(0, 1)
        cdf.set_xlim(left=0)
    return fig
