"""What every figure shares: labels and units, the Agg backend, the constrained layout,
saving, and how a failed run is marked."""

from __future__ import annotations

import os

import numpy as np

STRAIN_LABELS = (r"$\kappa_x$", r"$\kappa_y$", r"$\kappa_z$", r"$\epsilon_x$", r"$\epsilon_y$",
                 r"$\epsilon_z$")
#: Units of the strain columns: curvatures (first three) and stretch/shear (last three).
CURVATURE_UNIT, STRETCH_UNIT = "rad/m", "1"
CURVATURE_RATE_UNIT, STRETCH_RATE_UNIT = "rad/(m s)", "1/s"
ERROR_LABEL = r"$\max_i |\xi_i - \xi^d_i|$ (rad/m or 1)"
FAILED_COLOR = "tab:red"


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no screen)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure(*args, **kw):
    """``plt.subplots`` with the constrained layout (a suptitle never overlaps the axes)."""
    return pyplot().subplots(*args, layout="constrained", **kw)


def save_figure(fig, path):
    """Write ``fig`` to ``path`` (its folder created) at 110 dpi, close it, return ``path``."""
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def failure_time(sol):
    """The failure time of a run, or ``None`` when it succeeded."""
    if int(np.asarray(sol.status)) == 0:
        return None
    t = float(np.asarray(sol.failure_time))
    return t if np.isfinite(t) else float(np.asarray(sol.ts)[-1])


def mark_failure(ax, t, text=True):
    """A vertical dash-dot line at the failure time ``t`` (labelled when ``text``)."""
    ax.axvline(t, color=FAILED_COLOR, lw=1.0, ls="-.")
    if text:
        ax.text(t, 0.98, f" failed at t = {t:.3g} s", transform=ax.get_xaxis_transform(),
                color=FAILED_COLOR, fontsize=7, ha="left", va="top")


def floor_span(axes, fraction=0.05, absolute=1e-3):
    """Give every axis of a column a y-span of at least ``fraction`` of the column's
    largest value (and ``absolute``): round-off (1e-13) is drawn as the flat line it is,
    not blown up into an oscillation."""
    scale = max(max(abs(v) for v in ax.get_ylim()) for ax in axes)
    floor = max(absolute, fraction * scale)
    for ax in axes:
        lo, hi = ax.get_ylim()
        if hi - lo < 2 * floor:
            mid = 0.5 * (lo + hi)
            ax.set_ylim(mid - floor, mid + floor)


def positive(v):
    """Values for a log axis: non-positive entries (exact zeros) left out."""
    v = np.asarray(v, float)
    return np.where(v > 0, v, np.nan)
