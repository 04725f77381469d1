"""Comparisons across runs: wall-time bars and gain-sweep heat maps."""

from __future__ import annotations

import numpy as np

from .common import figure, pyplot, save_figure


def wall_time_bars(rows, path, *, title="time to steady state"):
    """Measured wall time beside the paper's, per configuration, log scale; extrapolated
    values hatched, missing ones (never settled, no estimate) written as such."""
    from matplotlib.patches import Patch

    plt = pyplot()
    configs = sorted({(r["pieces"], r["fast"], r["slow"]) for r in rows})
    fig, ax = figure(figsize=(7.8, 4.2))
    width = 0.2
    x = np.arange(len(configs))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    bars = [("spt", "wall_time", "SPT (this code)"), ("pd", "wall_time", "PD (this code)"),
            ("spt", "paper_time", "SPT (paper, A100)"), ("pd", "paper_time", "PD (paper, A100)")]
    any_extrapolated = False
    for i, (ctrl, key, label) in enumerate(bars):
        for j, cfg in enumerate(configs):
            match = [r for r in rows if (r["pieces"], r["fast"], r["slow"]) == cfg
                     and r["controller"] == ctrl]
            v = match[0].get(key) if match else None
            xi = x[j] + (i - 1.5) * width
            if v is None or not np.isfinite(v):
                if match:
                    ax.text(xi, 0.02, "n/a", transform=ax.get_xaxis_transform(), ha="center",
                            fontsize=7, rotation=90)
                continue
            extrapolated = key == "wall_time" and match[0].get("wall_time_kind") == "extrapolated"
            any_extrapolated |= extrapolated
            ax.bar(xi, v, width, color=colors[i], hatch="//" if extrapolated else None,
                   edgecolor="k" if extrapolated else None, lw=0.5)
    handles = [Patch(color=colors[i], label=label) for i, (_, _, label) in enumerate(bars)]
    if any_extrapolated:
        handles.append(Patch(facecolor="w", edgecolor="k", hatch="//", label="extrapolated"))
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{p} pieces ({f} fast / {s} slow)" for p, f, s in configs])
    ax.set_ylabel("wall time to steady state (s)")
    ax.legend(handles=handles, fontsize=8)
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y", which="both")
    return save_figure(fig, path)


def gain_heatmaps(results, kp, kd, path, *, panels=(("settling_time", "settling time (s)"),
                                                    ("cost", "cost J")),
                  gain_labels=None, caption=None):
    """Kp x Kd heatmaps per controller (columns) and quantity (rows): ``results`` maps a
    controller name to ``{key: (len(kp) * len(kd),) values, "status": ...}``.

    Every cell is written: its value, ``never`` (ran but did not settle in the
    horizon) or ``failed`` (the integrator failed, ``status != 0``) in black on light
    grey; a panel with no finite value says so instead of a colour bar.
    ``gain_labels``: ``{name: (kd axis label, kp axis label)}``; ``caption``: a line
    above the panels (e.g. what ``never`` means here).
    """
    from matplotlib.colors import LogNorm

    import textwrap

    names = list(results)
    width = max(5.5, 4.9 * len(names))
    fig, axes = figure(len(panels), len(names), figsize=(width, 3.7 * len(panels)),
                        squeeze=False)
    shape = (len(kp), len(kd))
    for j, name in enumerate(names):
        r = results[name]
        status = np.asarray(r["status"]).reshape(shape)
        for i, (key, label) in enumerate(panels):
            ax = axes[i, j]
            z = np.asarray(r[key], float).reshape(shape)
            ok = np.isfinite(z)
            ax.set_facecolor("0.85")  # cells without a value: light grey, black text
            ax.set_xlim(0, len(kd))
            ax.set_ylim(0, len(kp))
            if ok.any():
                positive = z[ok] > 0
                norm = (LogNorm(z[ok].min(), z[ok].max())
                        if positive.all() and z[ok].max() > 10 * z[ok].min() else None)
                im = ax.pcolormesh(np.arange(len(kd) + 1), np.arange(len(kp) + 1),
                                   np.ma.masked_invalid(z), shading="flat", cmap="viridis",
                                   norm=norm)
                if np.ptp(z[ok]) > 0:  # one value everywhere: a colour bar would mean nothing
                    fig.colorbar(im, ax=ax, label=label)
            else:
                empty = "all members failed" if np.all(status != 0) else "no member settled"
            for (yi, xi), v in np.ndenumerate(z):
                if np.isfinite(v):
                    cell = im.norm(v) if ok.any() else 0.0
                    text, color = f"{v:.3g}", ("k" if cell > 0.6 else "w")
                else:
                    text, color = ("failed" if status[yi, xi] != 0 else "never"), "k"
                ax.text(xi + 0.5, yi + 0.5, text, ha="center", va="center", color=color,
                        fontsize=7)
            ax.set_xticks(np.arange(len(kd)) + 0.5, [f"{v:.3g}" for v in kd])
            ax.set_yticks(np.arange(len(kp)) + 0.5, [f"{v:.3g}" for v in kp])
            xl, yl = (gain_labels or {}).get(name, ("Kd", "Kp"))
            ax.set_xlabel(xl)
            ax.set_ylabel(yl)
            ax.set_title(f"{name.upper()}: {label}" + ("" if ok.any() else f": {empty}"),
                         fontsize=10)
    if caption:
        fig.suptitle("\n".join(textwrap.wrap(caption, int(13 * width))), fontsize=9)
    return save_figure(fig, path)
