"""Time histories of one or several closed-loop runs: strains, Lyapunov functions, errors."""

from __future__ import annotations

import numpy as np

from .common import (CURVATURE_RATE_UNIT, CURVATURE_UNIT, ERROR_LABEL, FAILED_COLOR,
                     STRAIN_LABELS, STRETCH_RATE_UNIT, STRETCH_UNIT, failure_time, figure,
                     floor_span, mark_failure, positive, pyplot, save_figure)


def strain_histories(sol, reference, path, *, partition=None, title=""):
    """Per piece (rows): curvatures (rad/m), stretch and shear (1) and their rates
    (rad/(m s), 1/s); desired strain dashed; a failed run's failure time marked."""
    plt = pyplot()
    ts = np.asarray(sol.ts)
    q, qd = np.asarray(sol.q), np.asarray(sol.qd)
    n = q.shape[1] // 6
    q_d = np.asarray(reference(sol.ts[0])[0]).reshape(n, 6)
    fig, axes = figure(n, 4, figsize=(14, 1.45 * n + 1.3), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    failed = failure_time(sol)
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
                mark_failure(ax, failed, text=(p == 0 and j == 0))
    heads = (r"curvature $\kappa$ (dashed: $\kappa^d$)",
             r"stretch, shear $\epsilon$ (dashed: $\epsilon^d$)",
             r"curvature rate $\dot\kappa$", r"stretch, shear rate $\dot\epsilon$")
    for j, head in enumerate(heads):
        axes[0, j].set_title(head, fontsize=9)
        axes[-1, j].set_xlabel("t (s)")
        floor_span(axes[:, j])
    handles = [h for ax in axes[0, :2] for h in ax.get_legend_handles_labels()[0]]
    handles.append(plt.Line2D([], [], color="0.4", ls="--", lw=0.7, label="desired (dashed)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=7, fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def lyapunov_histories(sol, path, *, title="", lam=None, label=None, ylabel=None):
    r"""The controller's Lyapunov functions on a log scale.

    SPT (``V2`` and ``V3`` recorded): the fast ``V_2``, the slow ``V_3`` and the
    composite ``Sigma = (1 - lam) V_2 + lam V_3``; otherwise ``Sigma`` alone, named
    by ``label`` (e.g. the PD function ``V = 1/2 e_dot^T M e_dot + 1/2 e^T (Kp + K) e``)
    and ``ylabel``. A failed run is drawn up to its failure (marked).
    """
    ts = np.asarray(sol.sample_times)
    fig, ax = figure(figsize=(6.4, 3.9))
    composite = "V2" in sol.records and "V3" in sol.records
    if composite:
        lam_s = "\\lambda" if lam is None else f"{float(np.asarray(lam)):.2g}"
        series = [("V2", r"$V_2$: fast subsystem"), ("V3", r"$V_3$: slow subsystem"),
                  ("Sigma", rf"$\Sigma = (1-{lam_s})\,V_2 + {lam_s}\,V_3$: composite")]
        ylabel = "Lyapunov function\n(gain-weighted squared strain error)"
    else:
        series = [("Sigma", label or r"$\Sigma$: the controller's Lyapunov function")]
        ylabel = ylabel or "Lyapunov function"
    failed = failure_time(sol)
    keep = ts <= failed if failed is not None else np.ones(ts.shape, bool)
    for name, lab in series:
        v = sol.records.get(name)
        if v is not None:
            ax.semilogy(ts[keep], positive(v)[keep], label=lab)
    if failed is not None:
        mark_failure(ax, failed)
    ax.set_xlim(ts[0], float(np.asarray(sol.ts)[-1]))  # the whole horizon, failed or not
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
    plt = pyplot()
    fig, ax = figure(figsize=(6.6, 3.9))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, (ts, err)) in enumerate(curves.items()):
        c = colors[i % len(colors)]
        ts, err = np.asarray(ts), np.asarray(err, float)
        t_fail = (failures or {}).get(label)
        if t_fail is not None:
            keep = ts <= t_fail
            ax.semilogy(ts[keep], positive(err)[keep], color=c,
                        label=f"{label} (failed at t = {t_fail:.3g} s)")
            ax.plot([ts[keep][-1]], [positive(err)[keep][-1]], "x", color=FAILED_COLOR,
                    ms=8, mew=2)
        else:
            ax.semilogy(ts, positive(err), color=c, label=label)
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


def run_error_histories(runs, reference, path, *, band=None, title=""):
    r""":func:`error_histories` of several runs against one set point: ``{label:
    Solution}`` (each run's ``max_i |q_i - q^d_i|``, :func:`soro_spt.measures.strain_error`)."""
    from .. import measures

    curves = {label: (np.asarray(sol.ts), np.asarray(measures.strain_error(sol, reference)))
              for label, sol in runs.items()}
    return error_histories(curves, path, band=band, title=title)
