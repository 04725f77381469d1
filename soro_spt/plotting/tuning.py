"""The history of a gradient-based tuning: cost and gains per iteration
(experiments.tune_gains; docs/tuning.md)."""

from __future__ import annotations

import numpy as np

from .common import figure, save_figure

__all__ = ["tuning_history"]


def _log_if_wide(ax, values):
    """A log y axis when the positive values span more than a decade."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size and v.min() > 0 and v.max() > 10 * v.min():
        ax.set_yscale("log")


def tuning_history(res, path):
    """Cost, fast gains (dimensionless) and slow time scale (s) against the Adam
    iteration of a :class:`soro_spt.tune.TuneResult` (``costs``, ``gains`` with some of
    ``kp``, ``kd``, ``tau``); the lowest cost starred."""
    fast = [k for k in ("kp", "kd") if k in res.gains]
    panels = 1 + bool(fast) + ("tau" in res.gains)
    fig, axes = figure(1, panels, figsize=(4.4 * panels, 3.8), squeeze=False)
    axes = axes[0]
    it = np.arange(len(res.costs))
    best = int(np.nanargmin(res.costs)) if np.any(np.isfinite(res.costs)) else None
    axes[0].plot(it, res.costs, "o-")
    _log_if_wide(axes[0], res.costs)
    if best is not None:
        axes[0].plot(best, res.costs[best], "*", ms=14, color="tab:red", label="lowest J (kept)")
        axes[0].legend(fontsize=8)
    axes[0].set_ylabel("cost J (strain$^2$ s)")
    axes[0].set_title("closed-loop cost", fontsize=10)
    k = 1
    if fast:
        for name in fast:
            axes[k].plot(it, res.gains[name], "o-", label={"kp": "Kp", "kd": "Kd"}[name])
        _log_if_wide(axes[k], np.concatenate([res.gains[name] for name in fast]))
        axes[k].set_ylabel("fast-layer gain (1)")
        axes[k].set_title("fast gains Kp, Kd", fontsize=10)
        axes[k].legend(fontsize=8)
        k += 1
    if "tau" in res.gains:
        axes[k].plot(it, res.gains["tau"], "o-", color="tab:green")
        axes[k].set_ylabel(r"$\tau$ (s)")
        axes[k].set_title(r"slow time scale $\tau$", fontsize=10)
    for ax in axes:
        ax.set_xlabel("Adam iteration")
        ax.grid(alpha=0.3, which="both")
        ax.set_xticks(it)
    return save_figure(fig, path)
