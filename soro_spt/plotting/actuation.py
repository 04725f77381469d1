"""Figures of arms driven by a few actuators: the reachable workspace, the efforts over
time, the backbone of a batch's run, and the model box's outcome per controller."""

from __future__ import annotations

import numpy as np

from .common import figure, pyplot, save_figure
from .shapes import backbone_snapshots


def reachable_workspace(arm, tips, rest_backbone, target_tips, path, *, title=""):
    """The tips of equilibria of random admissible efforts (3D scatter, base frame), the
    unactuated arm drawn, the targets marked."""
    plt = pyplot()
    fig = plt.figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot(projection="3d")
    tips, rest, targets = (np.asarray(a) for a in (tips, rest_backbone, target_tips))
    ax.scatter(tips[:, 0], tips[:, 1], tips[:, 2], s=4, alpha=0.35, label="tips of random efforts")
    ax.plot(rest[:, 0], rest[:, 1], rest[:, 2], "k-", lw=2, label="no effort (gravity, tip load)")
    ax.scatter(targets[:, 0], targets[:, 1], targets[:, 2], c="C3", s=25, marker="x",
               label="targets")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title((title or "Reachable tips") + " (base frame; axes not to scale)", fontsize=10)
    return save_figure(fig, path)


def effort_histories(ts, efforts, names, lower, upper, path, *, title=""):
    """Each effort over time (held between samples), its bounds shaded where finite."""
    fig, ax = figure(1, 1, figsize=(8, 4))
    ts, efforts = np.asarray(ts), np.asarray(efforts)
    for k, name in enumerate(names):
        ax.step(ts[:-1], efforts[:, k], where="post", lw=1.0, label=name)
    lo = float(np.min(lower))
    ax.axhline(lo, color="k", lw=0.8, ls=":")
    hi = np.asarray(upper)
    if np.all(np.isfinite(hi)):
        ax.axhline(float(np.max(hi)), color="k", lw=0.8, ls=":")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("effort (N or Pa)")
    ax.legend(fontsize=7, ncol=4)
    ax.set_title(title or "Efforts written (held between samples)")
    return save_figure(fig, path)


def run_snapshots(arm, ts, q, path, *, times=(0.0, 0.5, 1.0, 2.0, 5.0), reference=None,
                  title=""):
    """:func:`~soro_spt.plotting.backbone_snapshots` of the samples of one run that did
    not fail, its times ``ts`` ``(n + 1,)`` and strains ``q`` ``(n + 1, 6N)`` (a run of
    :func:`~soro_spt.analysis.actuated_batch`, which returns no Solution)."""
    from ..simulate import Solution

    ts, q = np.asarray(ts), np.asarray(q)
    sol = Solution(ts=ts, q=q, qd=np.zeros_like(q), u=np.zeros((len(ts) - 1, q.shape[1])),
                   records={}, num_steps=np.zeros(len(ts) - 1, int), num_slow_steps=None,
                   status=0, failure_time=np.nan, failure_q=q[0], failure_qd=q[0], held=None)
    return backbone_snapshots(arm, sol, path, times=times, reference=reference, title=title)


def box_outcomes(rows, path, *, limit=0.01, title=""):
    """Per controller, the worst tip error over the targets of each box member (log
    scale), the limit drawn; failed runs at the top."""
    fig, ax = figure(1, 1, figsize=(8, 4.2))
    controllers = sorted({r["controller"] for r in rows})
    members = sorted({r["parameter"] for r in rows}, key=lambda m: (m != "nominal", m))
    width = 0.8 / max(1, len(controllers))
    top = 1.0
    for i, c in enumerate(controllers):
        worst = []
        for m in members:
            errs = [r["tip_error"] for r in rows if r["controller"] == c and r["parameter"] == m]
            errs = [top if (e is None or not np.isfinite(e)) else e for e in errs]
            worst.append(max(errs) if errs else np.nan)
        ax.bar(np.arange(len(members)) + i * width, worst, width, label=c)
    ax.axhline(limit, color="k", ls="--", lw=0.8, label=f"{limit * 1e3:g} mm")
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(members)) + 0.4 - width / 2)
    ax.set_xticklabels(members, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("worst tip error over the targets (m)")
    ax.legend(fontsize=8)
    ax.set_title(title or "Model-error box: worst tip error per member")
    return save_figure(fig, path)
