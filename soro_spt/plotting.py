"""Figures of closed-loop runs (matplotlib; imported only by experiments, never by numerics).

Every function writes one PNG and returns its path.
"""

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


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(*args, **kw):
    """``plt.subplots`` with the constrained layout (a suptitle never overlaps the axes)."""
    return _plt().subplots(*args, layout="constrained", **kw)


def save_figure(fig, path):
    """Write ``fig`` to ``path`` (its folder created) at 110 dpi, close it, return ``path``."""
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _failure(sol):
    """The failure time of a run, or ``None`` when it succeeded."""
    if int(np.asarray(sol.status)) == 0:
        return None
    t = float(np.asarray(sol.failure_time))
    return t if np.isfinite(t) else float(np.asarray(sol.ts)[-1])


def _mark_failure(ax, t, text=True):
    ax.axvline(t, color=FAILED_COLOR, lw=1.0, ls="-.")
    if text:
        ax.text(t, 0.98, f" failed at t = {t:.3g} s", transform=ax.get_xaxis_transform(),
                color=FAILED_COLOR, fontsize=7, ha="left", va="top")


def strain_histories(sol, reference, path, *, partition=None, title=""):
    """Per piece (rows): curvatures (rad/m), stretch and shear (1) and their rates
    (rad/(m s), 1/s); desired strain dashed; a failed run's failure time marked."""
    plt = _plt()
    ts = np.asarray(sol.ts)
    q, qd = np.asarray(sol.q), np.asarray(sol.qd)
    n = q.shape[1] // 6
    q_d = np.asarray(reference(sol.ts[0])[0]).reshape(n, 6)
    fig, axes = _figure(n, 4, figsize=(14, 1.45 * n + 1.3), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    failed = _failure(sol)
    columns = ((0, q, f"curvature ({CURVATURE_UNIT})", True),
               (3, q, f"stretch/shear ({STRETCH_UNIT})", True),
               (0, qd, f"curvature rate ({CURVATURE_RATE_UNIT})", False),
               (3, qd, f"stretch/shear rate ({STRETCH_RATE_UNIT})", False))
    for p in range(n):
        kind = ""
        if partition is not None:
            kind = " (fast)" if p in partition.fast else " (slow)"
        for j, (first, data, unit, desired) in enumerate(columns):
            ax = axes[p, j]
            for c in range(first, first + 3):
                ax.plot(ts, data[:, 6 * p + c], color=colors[c], lw=1.2, label=STRAIN_LABELS[c])
                if desired:
                    ax.axhline(q_d[p, c], color=colors[c], ls="--", lw=0.7)
            ax.set_ylabel(unit if j else f"piece {p + 1}{kind}\n{unit}", fontsize=7)
            ax.tick_params(labelsize=7)
            if failed is not None:
                _mark_failure(ax, failed, text=(p == 0 and j == 0))
    heads = (r"curvature $\kappa$ (dashed: $\kappa^d$)",
             r"stretch, shear $\epsilon$ (dashed: $\epsilon^d$)",
             r"curvature rate $\dot\kappa$", r"stretch, shear rate $\dot\epsilon$")
    for j, head in enumerate(heads):
        axes[0, j].set_title(head, fontsize=9)
        axes[-1, j].set_xlabel("t (s)")
        _floor_span(axes[:, j])
    handles = [h for ax in axes[0, :2] for h in ax.get_legend_handles_labels()[0]]
    handles.append(plt.Line2D([], [], color="0.4", ls="--", lw=0.7, label="desired (dashed)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=7, fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def _floor_span(axes, fraction=0.05, absolute=1e-3):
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


def backbone_snapshots(arm, sol, path, *, times=(0.0, 0.5, 1.0, 2.0, 5.0), reference=None,
                       title=""):
    """The backbone (base frame) at a few instants, x-y and x-z projections; the desired
    shape (``reference``) dashed; shapes after a failure are marked as frozen."""
    import jax

    from .kinematics import backbone

    ts = np.asarray(sol.ts)
    fig, axes = _figure(1, 2, figsize=(10, 4.2))
    plt = _plt()
    cmap = plt.get_cmap("viridis")
    times = sorted(set([t for t in times if t <= ts[-1] + 1e-12] + [float(ts[-1])]))
    ks = [int(np.argmin(np.abs(ts - t))) for t in times]
    qs = np.asarray(sol.q)[np.array(ks)]
    if reference is not None:
        qs = np.concatenate([qs, np.asarray(reference(sol.ts[-1])[0])[None]])
    shapes = np.asarray(jax.jit(jax.vmap(lambda q: backbone(arm, q)))(qs))
    failed = _failure(sol)
    for i, (k, b) in enumerate(zip(ks, shapes)):
        c = cmap(i / max(1, len(times) - 1))
        frozen = failed is not None and ts[k] >= failed
        label = f"t = {ts[k]:.2f} s" + (" (frozen: failed)" if frozen else "")
        axes[0].plot(b[:, 0], b[:, 1], color=c, label=label, ls=":" if frozen else "-")
        axes[1].plot(b[:, 0], b[:, 2], color=c, ls=":" if frozen else "-")
    if reference is not None:
        b = shapes[-1]
        axes[0].plot(b[:, 0], b[:, 1], "k--", lw=1.0, label=r"desired ($\xi^d$)")
        axes[1].plot(b[:, 0], b[:, 2], "k--", lw=1.0)
    for ax, lab in zip(axes, ("y", "z")):
        ax.set_xlabel("x (m, base frame)")
        ax.set_ylabel(f"{lab} (m, base frame)")
        ax.set_title(f"x-{lab} projection", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def _positive(v):
    """Values for a log axis: non-positive entries (exact zeros) left out."""
    v = np.asarray(v, float)
    return np.where(v > 0, v, np.nan)


def lyapunov_histories(sol, path, *, title="", lam=None, label=None, ylabel=None):
    r"""The controller's Lyapunov functions on a log scale.

    SPT (``V2`` and ``V3`` recorded): the fast ``V_2``, the slow ``V_3`` and the
    composite ``Sigma = (1 - lam) V_2 + lam V_3``; otherwise ``Sigma`` alone, named
    by ``label`` (e.g. the PD function ``V = 1/2 e_dot^T M e_dot + 1/2 e^T (Kp + K) e``)
    and ``ylabel``. A failed run is drawn up to its failure (marked).
    """
    ts = np.asarray(sol.ts)
    fig, ax = _figure(figsize=(6.4, 3.9))
    composite = sol.V2 is not None and sol.V3 is not None
    if composite:
        lam_s = "\\lambda" if lam is None else f"{float(np.asarray(lam)):.2g}"
        series = [("V2", r"$V_2$: fast subsystem"), ("V3", r"$V_3$: slow subsystem"),
                  ("Sigma", rf"$\Sigma = (1-{lam_s})\,V_2 + {lam_s}\,V_3$: composite")]
        ylabel = "Lyapunov function\n(gain-weighted squared strain error)"
    else:
        series = [("Sigma", label or r"$\Sigma$: the controller's Lyapunov function")]
        ylabel = ylabel or "Lyapunov function"
    failed = _failure(sol)
    keep = ts <= failed if failed is not None else np.ones(ts.shape, bool)
    for name, lab in series:
        v = getattr(sol, name)
        if v is not None:
            ax.semilogy(ts[keep], _positive(v)[keep], label=lab)
    if failed is not None:
        _mark_failure(ax, failed)
    ax.set_xlim(ts[0], ts[-1])  # the whole horizon, also after a failure
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def error_histories(curves, path, *, band=None, title="", failures=None, settling=None,
                    band_label="2 % band (of the initial error)"):
    r"""``max_i |q_i - q^d_i|`` against time for several runs: ``{label: (ts, err)}``.

    ``failures``: ``{label: t}`` of failed runs (marked, the error after ``t`` is the
    frozen state's); ``settling``: ``{label: t}`` settling times (dotted verticals).
    """
    plt = _plt()
    fig, ax = _figure(figsize=(6.6, 3.9))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, (ts, err)) in enumerate(curves.items()):
        c = colors[i % len(colors)]
        ts, err = np.asarray(ts), np.asarray(err, float)
        t_fail = (failures or {}).get(label)
        if t_fail is not None:
            keep = ts <= t_fail
            ax.semilogy(ts[keep], _positive(err)[keep], color=c,
                        label=f"{label} (failed at t = {t_fail:.3g} s)")
            ax.plot([ts[keep][-1]], [_positive(err)[keep][-1]], "x", color=FAILED_COLOR,
                    ms=8, mew=2)
        else:
            ax.semilogy(ts, _positive(err), color=c, label=label)
        t_set = (settling or {}).get(label)
        if t_set is not None:
            ax.axvline(t_set, color=c, ls=":", lw=1.0)
            ax.text(t_set, 0.02, f" settled {t_set:.3g} s", color=c, fontsize=7,
                    transform=ax.get_xaxis_transform(), rotation=90, va="bottom")
    if band is not None:
        ax.axhline(band, color="k", ls=":", lw=0.8, label=band_label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ERROR_LABEL)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def wall_time_bars(rows, path, *, title="time to steady state"):
    """Measured wall time beside the paper's, per configuration, log scale; extrapolated
    values hatched, missing ones (never settled, no estimate) written as such."""
    from matplotlib.patches import Patch

    plt = _plt()
    configs = sorted({(r["pieces"], r["fast"], r["slow"]) for r in rows})
    fig, ax = _figure(figsize=(7.8, 4.2))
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
    fig, axes = _figure(len(panels), len(names), figsize=(width, 3.7 * len(panels)),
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
