"""Robustness maps: measures of runs against each model parameter's error, and at the
corners of the model-error box (experiments.robustness; docs/robustness.md)."""

from __future__ import annotations

import math
import os

import numpy as np

from .common import pyplot, save_figure

__all__ = ["robustness_maps"]


def _corner_label(errors, parameters):
    sign = {True: "+", False: "-"}
    short = {"young": "E", "viscosity": "Y", "density": "\u03c1", "tip_force": "F"}
    return " ".join(f"{short[p]}{sign[errors[p] > 0]}" for p in parameters)


def robustness_maps(rows, out, settings, *, parameters, labels, box):
    """``out/robustness.png`` (final error and settling time against each parameter's
    error, one curve per controller; failures as crosses at the top) and
    ``out/corners.png`` (the same measures at the corners of the box).

    **Arguments:** ``rows``: dicts with ``controller``, ``parameter`` (one of
    ``parameters`` or ``"corner"``), ``errors``, ``status``, ``final_error``,
    ``settling_time``; ``settings``: ``h_fast``, ``slow_every``, ``t1``, ``band``,
    ``min_dwell``; ``labels``: a parameter's name on the axes; ``box``: the corners'
    half-widths (``young``, ``density`` in the label).

    **Returns:** the paths written.
    """
    import matplotlib.transforms as mtransforms
    from matplotlib.lines import Line2D

    plt = pyplot()

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    colors = dict(zip(controllers, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    markers = dict(zip(controllers, "osDPhv<>"))
    # the row near the top of each panel where a controller's failures are marked
    lane = {c: 0.96 - 0.055 * i for i, c in enumerate(controllers)}
    params = [p for p in parameters if any(r["parameter"] == p for r in rows)]
    measures_ = (("final_error", "final strain error at t1 (rad/m or 1)"),
                 ("settling_time", "settling time (s)"))
    title = (f"Controller's model wrong, plant exact: experiment 1 (6 pieces, 4 fast / 2 slow), "
             f"torque held, h_f = {settings['h_fast']:g} s, h_s = "
             f"{settings['slow_every'] * settings['h_fast']:g} s, {settings['t1']:g} s simulated")
    keys = [Line2D([], [], ls="-", marker=markers[c], color=colors[c], ms=5, label=c.upper())
            for c in controllers]
    keys += [Line2D([], [], ls="", marker="x", color="k", ms=6, mew=1.6,
                    label="failed (integrator stopped)"),
             Line2D([], [], ls="", marker="^", color="k", mfc="none", ms=5,
                    label=f"ran to t1, never settled ({settings['band']:.0%} band, "
                          f">= {settings['min_dwell']:g} s inside)")]

    def plot(ax, xs, rs, key, c, connect):
        top = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
        ys = np.array([r[key] if r["status"] == 0 and r[key] is not None else np.nan
                       for r in rs], float)
        xs = np.asarray(xs, float)
        if connect:  # a line only between neighbouring runs that did not fail
            ax.plot(xs, ys, "-", color=colors[c], lw=1.2)
        ax.plot(xs, ys, markers[c], color=colors[c], ms=4.5, ls="")
        failed = [x for x, r in zip(xs, rs) if r["status"] != 0]
        never = [x for x, r in zip(xs, rs) if r["status"] == 0 and r[key] is None]
        for where, style in ((failed, dict(marker="x", ms=6, mew=1.6)),
                             (never, dict(marker="^", ms=5, mfc="none"))):
            if where:  # (an empty unclipped line would upset the constrained layout)
                line, = ax.plot(where, [lane[c]] * len(where), ls="", color=colors[c],
                                transform=top, clip_on=False, **style)
                line.set_in_layout(False)

    def finish(axes_row, key, label, values):
        axes_row[0].set_ylabel(label)
        for ax in axes_row:
            ax.set_yscale("log")
            ax.grid(True, which="major", alpha=0.3)
        _log_limits(axes_row, values, len(controllers))
        if not any(v is not None for v in values):
            for ax in axes_row:
                ax.text(0.5, 0.4, "no run settled within t1" if key == "settling_time"
                        else "every run failed", transform=ax.transAxes, ha="center",
                        va="center", color="0.4", fontsize=9)

    def errors_of(row):
        return tuple(row["errors"][p] for p in parameters)

    paths = []
    if params:
        fig, axes = plt.subplots(2, len(params), figsize=(3.7 * len(params) + 0.4, 7.0),
                                 squeeze=False, layout="constrained", sharey="row")
        for j, p in enumerate(params):
            for c in controllers:
                rs = sorted((r for r in rows if r["controller"] == c and r["parameter"] == p),
                            key=lambda r: r["errors"][p])
                xs = [100 * r["errors"][p] for r in rs]
                for i, (key, _) in enumerate(measures_):
                    plot(axes[i, j], xs, rs, key, c, connect=True)
            axes[1, j].set_xlabel(f"{labels[p]}: model error (%)")
            axes[0, j].set_title(labels[p])
            for ax in axes[:, j]:
                ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
        for i, (key, label) in enumerate(measures_):
            finish(axes[i], key, label,
                   [r[key] for r in rows if r["parameter"] in params and r["status"] == 0])
        fig.legend(handles=keys, loc="outside lower center", ncol=min(len(keys), 3), fontsize=8,
                   frameon=False)
        fig.suptitle(title, fontsize=9.5)
        paths.append(save_figure(fig, os.path.join(out, "robustness.png")))

    corner_rows = [r for r in rows if r["parameter"] == "corner"]
    if corner_rows:
        order = sorted({errors_of(r) for r in corner_rows})
        ticks = [_corner_label(dict(zip(parameters, k)), parameters) for k in order]
        fig, axes = plt.subplots(2, 1, figsize=(10.5, 7.0), squeeze=False, layout="constrained",
                                 sharex=True)
        dodge = {c: 0.14 * (i - (len(controllers) - 1) / 2) for i, c in enumerate(controllers)}
        for c in controllers:
            rs = {errors_of(r): r for r in corner_rows if r["controller"] == c}
            xs = [i + dodge[c] for i, k in enumerate(order) if k in rs]
            sel = [rs[k] for k in order if k in rs]
            for i, (key, _) in enumerate(measures_):
                plot(axes[i, 0], xs, sel, key, c, connect=False)
        for i, (key, label) in enumerate(measures_):
            finish(axes[i], key, label, [r[key] for r in corner_rows if r["status"] == 0])
        for k in range(len(order) - 1):
            for ax in axes[:, 0]:
                ax.axvline(k + 0.5, color="0.85", lw=0.6)
        axes[1, 0].set_xticks(range(len(order)), ticks, rotation=45, ha="right", fontsize=8)
        axes[1, 0].set_xlim(-0.6, len(order) - 0.4)
        axes[1, 0].set_xlabel(f"corner of the box: Young's modulus E and viscosity Y "
                              f"+-{box['young']:.0%}, density \u03c1 and tip load F "
                              f"+-{box['density']:.0%}")
        fig.legend(handles=keys, loc="outside lower center", ncol=min(len(keys), 3), fontsize=8,
                   frameon=False)
        fig.suptitle("Corners of the model-error box\n" + title, fontsize=9.5)
        paths.append(save_figure(fig, os.path.join(out, "corners.png")))
    return paths


def _log_limits(axes, values, lanes):
    """Shared log limits leaving the top of each panel to the failure marks (one lane
    per controller, on a grey band)."""
    import matplotlib.patches as mpatches
    import matplotlib.ticker as mticker

    v = [x for x in values if x is not None and x > 0 and math.isfinite(x)]
    lo, hi = (min(v), max(v)) if v else (0.3, 3.0)
    lo, hi = lo / 2.5, hi * 2.5
    free = 1.0 - 0.055 * lanes - 0.06  # fraction of the height left to the data
    top = lo * 10 ** (np.log10(hi / lo) / free)
    decades = [10.0 ** k for k in range(int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi))) + 1)
               if lo <= 10.0 ** k <= hi]
    for ax in axes:
        ax.set_ylim(lo, top)
        if decades:  # no tick labels in the band of the failure marks
            ax.yaxis.set_major_locator(mticker.FixedLocator(decades))
        ax.yaxis.set_minor_locator(mticker.NullLocator())
        ax.add_patch(mpatches.Rectangle((0.0, free + 0.02), 1.0, 1.0, transform=ax.transAxes,
                                        color="0.94", zorder=0, in_layout=False))
