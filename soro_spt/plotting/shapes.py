"""The arm's backbone at a few instants."""

from __future__ import annotations

import numpy as np

from .common import failure_time, figure, pyplot, save_figure


def backbone_snapshots(arm, sol, path, *, times=(0.0, 0.5, 1.0, 2.0, 5.0), reference=None,
                       title=""):
    """The backbone (base frame) at a few instants, x-y and x-z projections; the desired
    shape (``reference``) dashed; shapes after a failure are marked as frozen."""
    import jax

    from ..kinematics import backbone

    ts = np.asarray(sol.ts)
    fig, axes = figure(1, 2, figsize=(10, 4.2))
    plt = pyplot()
    cmap = plt.get_cmap("viridis")
    times = sorted(set([t for t in times if t <= ts[-1] + 1e-12] + [float(ts[-1])]))
    ks = [int(np.argmin(np.abs(ts - t))) for t in times]
    qs = np.asarray(sol.q)[np.array(ks)]
    if reference is not None:
        qs = np.concatenate([qs, np.asarray(reference(sol.ts[-1])[0])[None]])
    shapes = np.asarray(jax.jit(jax.vmap(lambda q: backbone(arm, q)))(qs))
    failed = failure_time(sol)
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
