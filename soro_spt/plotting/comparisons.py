"""Comparisons across runs: wall times to steady state and gain-sweep heat maps."""

from __future__ import annotations

import numpy as np

from .common import figure, save_figure


def wall_time_points(rows, path, *, title="time to steady state (filled: measured; open: "
                                          "extrapolated)"):
    """Wall time to steady state beside the paper's, per configuration, log scale, as
    points (a log axis has no zero for bars to start from); extrapolated values are
    open markers, labelled. ``rows``: Table 1 rows (``pieces``, ``fast``, ``slow``,
    ``controller``, ``wall_time``, ``paper_time``, ``extrapolated``)."""
    configs = sorted({(r["pieces"], r["fast"], r["slow"]) for r in rows})
    fig, ax = figure(figsize=(7.8, 4.2))
    x = np.arange(len(configs))
    series = [("spt", "wall_time", "SPT (this code)", "C0", "o"),
              ("pd", "wall_time", "PD (this code)", "C1", "o"),
              ("spt", "paper_time", "SPT (paper, A100)", "C0", "s"),
              ("pd", "paper_time", "PD (paper, A100)", "C1", "s")]
    for i, (ctrl, key, label, color, marker) in enumerate(series):
        xs, ys, hollow = [], [], []
        for j, cfg in enumerate(configs):
            match = [r for r in rows if (r["pieces"], r["fast"], r["slow"]) == cfg
                     and r["controller"] == ctrl]
            v = match[0].get(key) if match else None
            if v is None:
                continue
            xi = x[j] + (i - 1.5) * 0.12
            extrapolated = key == "wall_time" and match[0]["extrapolated"]
            xs.append(xi)
            ys.append(v)
            hollow.append(extrapolated)
            if extrapolated:
                ax.annotate("extrapolated", (xi, v), textcoords="offset points", xytext=(4, 4),
                            fontsize=7, color=color)
        xs, ys, hollow = np.array(xs), np.array(ys), np.array(hollow, bool)
        if xs.size:
            ax.plot(xs[~hollow], ys[~hollow], marker, color=color, label=label, ms=7)
            if hollow.any():
                ax.plot(xs[hollow], ys[hollow], marker, mfc="none", color=color, ms=7,
                        label=f"{label}, extrapolated")
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{p} pieces ({f} fast / {s} slow)" for p, f, s in configs])
    ax.set_ylabel("wall time to steady state (s)")
    ax.grid(alpha=0.3, axis="y", which="both")
    ax.legend(fontsize=7, loc="center right")
    ax.set_title(title, fontsize=10)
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
