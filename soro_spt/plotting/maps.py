"""Maps of the sampled loop's spectral radius over sampling rates
(``experiments.rates``)."""

from __future__ import annotations

from .common import pyplot, save_figure

__all__ = ["radius_label", "spectral_radius_map"]


def radius_label(rho) -> str:
    """A spectral radius for a table cell: 3 digits, or its distance to 1 when it is
    within 1 % of 1 (``1-1.1e-5``: stable, ``1+2e-3``: unstable)."""
    if rho is None:
        return "-"
    d = rho - 1.0
    if abs(d) < 1e-12:  # marginal (round-off either side)
        return "1"
    if abs(d) < 0.01:
        mant, exp = f"{abs(d):.1e}".split("e")
        return f"1{'-' if d < 0 else '+'}{mant.rstrip('0').rstrip('.')}e{int(exp)}"
    return f"{rho:.3g}"


#: Colour range of the map: radii below 1 down to the smallest on the grid, above 1 up
#: to this (darker beyond).
RED_LIMIT = 100.0


def spectral_radius_map(rows, path):
    """One panel per controller and hold: the spectral radius over ``h_f`` x ``m`` on a
    log colour scale (blue stable, red unstable, white at 1), each cell labelled, the
    radius-1 contour in black."""
    import numpy as np
    from matplotlib.colors import TwoSlopeNorm

    plt = pyplot()

    panels = list(dict.fromkeys((r["controller"], r["hold"]) for r in rows))
    hs = sorted({r["h_fast"] for r in rows})
    ms = sorted({r["slow_every"] for r in rows})
    ncol = len({p[1] for p in panels})
    nrow = -(-len(panels) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.4 * ncol + 1.0, 3.3 * nrow + 0.6),
                             squeeze=False, layout="constrained")
    grids = {}
    for c, hold in panels:
        R = np.full((len(ms), len(hs)), np.nan)
        for r in rows:
            if (r["controller"], r["hold"]) == (c, hold) and r["spectral_radius"] is not None:
                R[ms.index(r["slow_every"]), hs.index(r["h_fast"])] = r["spectral_radius"]
        grids[(c, hold)] = R
    low = min(np.nanmin(R) for R in grids.values())
    vmin = min(np.log10(low), -0.02) if np.isfinite(low) and low > 0 else -1.0
    norm = TwoSlopeNorm(vmin=vmin, vcenter=0.0, vmax=np.log10(RED_LIMIT))
    X, Y = np.log10(hs), np.log10(ms)
    mesh = None
    for k, (c, hold) in enumerate(panels):
        ax = axes[k // ncol, k % ncol]
        R = grids[(c, hold)]
        G = np.log10(R)
        mesh = ax.pcolormesh(X, Y, np.minimum(G, norm.vmax), cmap="RdBu_r", norm=norm,
                             shading="nearest")
        if len(hs) > 1 and len(ms) > 1 and np.nanmin(G) < 0 < np.nanmax(G):
            ax.contour(X, Y, G, levels=[0.0], colors="k", linewidths=1.3, alpha=0.8)
        for i in range(len(ms)):
            for j in range(len(hs)):
                if np.isfinite(R[i, j]):
                    dark = G[i, j] > 0.6 * norm.vmax or G[i, j] < 0.6 * norm.vmin
                    ax.text(X[j], Y[i], radius_label(R[i, j]), ha="center", va="center",
                            fontsize=6, color="w" if dark else "k")
        ax.set_xticks(X, [f"{h * 1e3:g}" for h in hs])
        ax.set_yticks(Y, [str(m) for m in ms])
        ax.set_xlabel("fast period $h_f$ (ms)")
        ax.set_ylabel("$m = h_s / h_f$")
        ax.set_title(f"{c.upper()}, {hold} hold", fontsize=10)
    for k in range(len(panels), nrow * ncol):
        axes[k // ncol, k % ncol].set_visible(False)
    cb = fig.colorbar(mesh, ax=axes, shrink=0.6, extend="max")
    below = [t for t in (0.2, 0.4, 0.6, 0.8, 0.9) if np.log10(t) >= vmin]
    ticks = below + [1.0, 2.0, 10.0, RED_LIMIT]
    cb.set_ticks(np.log10(ticks), labels=[f"{t:g}" for t in ticks])
    cb.set_label("spectral radius over one slow period (log scale)")
    fig.suptitle("Closed loop linearised at the target: experiment 1 (6 pieces, 4 fast / 2 slow, "
                 "Kp = 5, Kd = 0.5)\nblack contour: radius = 1 (stable to its left / below); "
                 "cells near 1 show 1 - x (stable) or 1 + x (unstable)", fontsize=10)
    return save_figure(fig, path)
