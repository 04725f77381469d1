r"""Sampled-data stability at the target: spectral radius of the closed loop over one
slow period, on a grid of fast periods ``h_f`` and rate ratios ``m = h_s / h_f``.

    python -m experiments.rates --quick
    python -m experiments.rates --controllers spt pd --holds torque

For each controller (experiments/controllers.py, experiment 1's gains on its arm:
6 pieces, 4 fast / 2 slow, experiments/paper.py) and each hold (``acceleration``:
targets held, torque re-formed from the model between samples; ``torque``: zero-order
hold of the torque), the closed loop of :func:`soro_spt.simulate` over one slow period,
``z = (q, qd, held) -> z+``, is linearised at the target equilibrium (``q = q^d``,
``qd = 0``, the controller's steady held values; the held values that the first sample
of a period overwrites drop out). The target is stable for the sampled loop iff the
spectral radius of that Jacobian is below 1.

The linearisation follows the simulator's schedule exactly (slow sample, then per fast
period: fast sample, output, plant over ``h_f``) with ``jax.jacfwd`` of the
controller's protocol calls and of the plant's vector field; the plant's flow over a
period is the matrix exponential of the linearised field (exact: the target does not
move). Why not ``jax.jacfwd`` through ``soro_spt.simulate`` itself: docs/controllers.md,
"Robustness and sampled-data stability" (no forward mode through its solver, and at
the equilibrium its explicit solver takes one step per period, whose linearisation is
the integrator's, not the arm's). tests/test_rates.py checks the prediction against
perturbed simulations.

Rows (--json): controller, hold, h_fast, slow_every, h_slow, spectral_radius, stable,
dominant eigenvalue. Figure: --out/rates.png, one panel per controller and hold, the
radius as colour and its level 1 as a black contour.
"""

from __future__ import annotations

import os
import time

from experiments import cli, paper, records

CONFIG = paper.EXPERIMENT_1
HOLDS = ("acceleration", "torque")
#: The full grid: fast periods (s) and rate ratios.
H_FAST = (2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2)
SLOW_EVERY = (1, 2, 5, 10, 20)
#: --quick: the corners the issue names (1 ms and 10 ms, m = 1 and 10) and 3 ms.
QUICK_H_FAST = (1e-3, 3e-3, 1e-2)
QUICK_SLOW_EVERY = (1, 10)
#: --quick: the paper's two laws (--controllers for the others).
QUICK_CONTROLLERS = ("pd", "spt")
QUICK_COST = ("the paper's two laws (pd, spt; --controllers for more), both holds, on a "
              "3 x 2 grid (h_f = 1, 3, 10 ms; m = 1, 10). The Jacobians compile once per "
              "controller (15-20 s each on the 2-core CPU, seconds from the compilation "
              "cache), then the 12 grid points take under a second: 38 s in all from an "
              "empty compilation cache, 12 s from a warm one (every controller: 87 s and "
              "27 s)")


# ---------------------------------------------------------------- the linearisation

def _flatten(held):
    """``(vector of the inexact leaves of held, vector -> held)``."""
    import equinox as eqx
    from jax.flatten_util import ravel_pytree

    dyn, static = eqx.partition(held, eqx.is_inexact_array)
    v, unravel = ravel_pytree(dyn)
    return v, (lambda w: eqx.combine(unravel(w), static))


class Linearisation:
    r"""The pieces of the closed loop at the target ``x* = (q^d, 0)`` and their Jacobians,
    for both holds, from one jitted function (compiled once per controller, evaluated
    for any ``h_f``, ``m``).

    :meth:`sample` ``(layer, v, t) -> (v+, dv+/dx, dv+/dv)``: the controller's slow or
    fast sample at ``x*`` (``v``: the flattened held pytree). :meth:`output`
    ``(hold, v, t)``: for ``hold="torque"`` ``(f, A, B, u, du/dx, du/dv)``, the held
    torque ``u`` and the plant field ``f(x, u)`` with ``A = df/dx``, ``B = df/du``; for
    ``hold="acceleration"`` ``(f, A, B)`` of the closed field ``f(x, torque(x, v))``,
    ``B = df/dv``. All share one evaluation of the model at the state (the controller's
    model is the plant).
    """

    def __init__(self, arm, controller, reference):
        import equinox as eqx
        import jax
        import jax.numpy as jnp

        from soro_spt import ModelTerms

        controller.check(arm)
        self.arm, self.controller, self.reference = arm, controller, reference
        n = arm.dof
        self.n = n
        q_d = jnp.asarray(reference(0.0)[0])
        zero = jnp.zeros_like(q_d)
        self.x_star = jnp.concatenate([q_d, zero])
        held0 = controller.init(ModelTerms(arm, q_d, zero), 0.0, q_d, zero, reference(0.0))
        self.v0, unravel = _flatten(held0)
        # the held values before the first sample, at any clock time (jitted: eager model
        # evaluations are slow)
        self._init = eqx.filter_jit(lambda t: _flatten(
            controller.init(ModelTerms(arm, q_d, zero), t, q_d, zero, reference(t)))[0])
        self.unravel = unravel
        self.held_size = int(self.v0.size)

        def pieces(x, v, u_in, t):
            q, qd = x[:n], x[n:]
            terms = ModelTerms(arm, q, qd)  # one model evaluation for every piece below
            ref = reference(t)
            held = unravel(v)
            u = controller.held_torque(terms, q, qd, held)
            # the field at the held torque, differentiated at fixed torque (d/du: u_in)
            u_fixed = u_in + jax.lax.stop_gradient(u)
            return dict(slow=_flatten(controller.sample_slow(terms, t, q, qd, ref, held))[0],
                        fast=_flatten(controller.sample_fast(terms, t, q, qd, ref, held))[0],
                        u=u, f_torque=jnp.concatenate([qd, terms.accelerations(u_fixed)]),
                        f_acceleration=jnp.concatenate(
                            [qd, terms.accelerations(controller.torque(terms, q, qd, held))]))

        @eqx.filter_jit
        def evaluate(x, v, u, t):
            return pieces(x, v, u, t), jax.jacfwd(pieces, argnums=(0, 1, 2))(x, v, u, t)

        self._evaluate = evaluate
        self._u0 = jnp.zeros(n)
        self._memo, self._flows = {}, {}
        self._time_invariant = None

    def _at(self, v, t):
        """Every piece and its Jacobians at ``(x*, v)`` and time ``t``, memoised (in a
        steady period the held values repeat; without the clock when the pieces do not
        depend on it)."""
        import jax.numpy as jnp
        import numpy as np

        def evaluate(v, t):
            # t as an array: a Python float would be a static argument (a compile per time)
            val, jac = self._evaluate(self.x_star, jnp.asarray(v), self._u0,
                                      jnp.asarray(t, float))
            return ({k: np.asarray(a) for k, a in val.items()},
                    {k: tuple(np.asarray(b) for b in a) for k, a in jac.items()})

        if self._time_invariant is None:
            # A controller whose pieces at the target do not depend on the clock (a set
            # point, no time in its held values) needs one evaluation per held value.
            one, two = evaluate(self.v0, 0.0), evaluate(self.v0, 0.37)
            self._time_invariant = all(
                np.array_equal(x, y) for x, y in zip(_leaves(one), _leaves(two)))
        v = np.asarray(v, float)
        key = (v.tobytes(), None if self._time_invariant else float(t))
        if key not in self._memo:
            if len(self._memo) > 4096:
                self._memo.clear()
            self._memo[key] = evaluate(v, t)
        return self._memo[key]

    def sample(self, layer, v, t):
        val, jac = self._at(v, t)
        return val[layer], jac[layer][0], jac[layer][1]

    def output(self, hold, v, t):
        val, jac = self._at(v, t)
        if hold == "torque":
            f = jac["f_torque"]
            return val["f_torque"], f[0], f[2], val["u"], jac["u"][0], jac["u"][1]
        if hold == "acceleration":
            f = jac["f_acceleration"]
            return val["f_acceleration"], f[0], f[1]
        raise ValueError(f"hold must be one of {HOLDS}, got {hold!r}")

    def steady_held(self, hold: str, h_fast: float, slow_every: int):
        """The held values at the start of a slow period (clock at 0) after one slow
        period of samples at the target, from ``controller.init`` at ``t = -h_s``;
        returns ``(held vector, residuals)``: ``plant``: max |qdd| at the target under
        the controller's outputs during a second period (0 at an equilibrium),
        ``drift``: max change of those outputs (the held torque, or the closed field)
        from the first period to the second."""
        import jax.numpy as jnp
        import numpy as np

        m, h = int(slow_every), float(h_fast)
        v = np.asarray(self._init(jnp.asarray(-m * h, float)))
        outputs, v_start = [], None
        for start in (-m * h, 0.0):
            if start == 0.0:
                v_start = v
            for j in range(m):
                t = start + j * h
                if j == 0:
                    v = self.sample("slow", v, t)[0]
                v = self.sample("fast", v, t)[0]
                outputs.append(self.output(hold, v, t))
        first, second = outputs[:m], outputs[m:]
        plant = max(float(np.abs(o[0][self.n:]).max()) for o in second)
        k = 3 if hold == "torque" else 0
        drift = max(float(np.abs(a[k] - b[k]).max()) for a, b in zip(first, second))
        return np.asarray(v_start), dict(plant=plant, drift=drift)

    def period_map(self, hold: str, h_fast: float, slow_every: int):
        r"""The Jacobian of ``z = (q, qd, held) -> z+`` over one slow period at the target
        (``(2n + held_size)`` square) and the residuals of :meth:`steady_held`."""
        import numpy as np
        from scipy.linalg import expm

        m, h = int(slow_every), float(h_fast)
        v, residuals = self.steady_held(hold, h, m)
        nx, nv = 2 * self.n, v.size
        T = np.eye(nx + nv)
        for j in range(m):
            t = j * h
            for layer in (("slow", "fast") if j == 0 else ("fast",)):
                v, dx, dv = self.sample(layer, v, t)
                S = np.eye(nx + nv)
                S[nx:, :nx], S[nx:, nx:] = dx, dv
                T = S @ T
            out = self.output(hold, v, t)
            if hold == "torque":
                _, A, B, _, du_dx, du_dv = out
                # the torque written at the sample is constant over the period
                B_z = B @ np.hstack([du_dx, du_dv])
            else:
                _, A, B_v = out
                B_z = np.hstack([np.zeros((nx, nx)), B_v])
            # x' = A x + B_z z0 over h: x(h) = Phi x0 + Gamma B_z z0, both from one expm
            big = np.zeros((nx + nx + nv, nx + nx + nv))
            big[:nx, :nx], big[:nx, nx:] = A, B_z
            key = (big.tobytes(), h)
            if key not in self._flows:
                if len(self._flows) > 256:
                    self._flows.clear()
                self._flows[key] = expm(big * h)
            E = self._flows[key]
            P = np.eye(nx + nv)
            P[:nx, :] = E[:nx, nx:]
            P[:nx, :nx] += E[:nx, :nx]
            T = P @ T
        return T, residuals


def _leaves(tree):
    import jax

    return jax.tree_util.tree_leaves(tree)


def spectral_radius(J):
    """``(max |lambda|, the eigenvalue that attains it)`` of a square matrix."""
    import numpy as np

    ev = np.linalg.eigvals(np.asarray(J))
    k = int(np.argmax(np.abs(ev)))
    return float(np.abs(ev[k])), complex(ev[k])


# ---------------------------------------------------------------- command line

def _parse(argv):
    from experiments import controllers

    ap = cli.parser("experiments.rates", __doc__, quick=QUICK_COST)
    names = sorted(controllers.CONTROLLERS)
    ap.add_argument("--controllers", nargs="+", choices=names, default=None, metavar="NAME",
                    help=f"controllers (default all: {' '.join(names)}; --quick: "
                         f"{' '.join(QUICK_CONTROLLERS)})")
    ap.add_argument("--holds", nargs="+", choices=HOLDS, default=list(HOLDS),
                    help="holds (default both)")
    ap.add_argument("--h-fast", type=cli.positive, nargs="+", default=None, metavar="S",
                    help=f"fast periods, s (default {' '.join(f'{h:g}' for h in H_FAST)})")
    ap.add_argument("--slow-every", type=cli.positive_int, nargs="+", default=None,
                    metavar="M", help="rate ratios h_s / h_f (default "
                                      f"{' '.join(str(m) for m in SLOW_EVERY)})")
    a = ap.parse_args(argv)
    a.controllers = a.controllers or list(QUICK_CONTROLLERS if a.quick else names)
    a.h_fast = sorted(set(a.h_fast or (QUICK_H_FAST if a.quick else H_FAST)))
    a.slow_every = sorted(set(a.slow_every or (QUICK_SLOW_EVERY if a.quick else SLOW_EVERY)))
    return a


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _parse(argv)
    cli.check_writable(json_path=a.json, folders=() if a.no_figures else (a.out,))
    cli.start_jax(a)
    from experiments import controllers

    arm, partition, reference = paper.setup(CONFIG)
    rows, timings = [], {}
    t_all = time.perf_counter()
    for name in a.controllers:
        ctrl = controllers.make(name, CONFIG, partition)
        t0 = time.perf_counter()
        lin = Linearisation(arm, ctrl, reference)
        with cli.compiling(f"{name}: the Jacobians at the target"):
            lin.output("torque", lin.v0, 0.0)
        for hold in a.holds:
            for h in a.h_fast:
                for m in a.slow_every:
                    J, res = lin.period_map(hold, h, m)
                    rho, lam = spectral_radius(J)
                    rows.append(dict(controller=name, hold=hold, h_fast=h, slow_every=m,
                                     h_slow=h * m, spectral_radius=rho, stable=rho < 1,
                                     eigenvalue=[lam.real, lam.imag],
                                     equilibrium_residual=res["plant"],
                                     held_drift=res["drift"]))
        timings[name] = time.perf_counter() - t0
        print(f"{name}: {len(a.holds) * len(a.h_fast) * len(a.slow_every)} grid points in "
              f"{cli.fmt(timings[name])} s", flush=True)
    wall = time.perf_counter() - t_all
    shown = [dict(r, radius=radius_label(r["spectral_radius"]),
                  verdict="stable" if r["stable"] else "unstable") for r in rows]
    print(cli.table(shown, [("controller", "ctrl"), ("hold", "hold"), ("h_fast", "h_f (s)"),
                            ("slow_every", "m"), ("radius", "radius"), ("verdict", ""),
                            ("equilibrium_residual", "|qdd| at target")]))
    figs = []
    if not a.no_figures:
        figs.append(figure(rows, os.path.join(a.out, "rates.png")))
        print("figure:", figs[0])
    print(f"wall time {cli.fmt(wall)} s")
    records.write_json(
        a.json, experiment="rates", command=records.command_line("experiments.rates", argv),
        config=dict(arm="paper", pieces=CONFIG["pieces"], fast=CONFIG["fast"],
                    kp=CONFIG["kp"], kd=CONFIG["kd"], strain=list(CONFIG["strain"]),
                    controllers=a.controllers, holds=a.holds, h_fast=a.h_fast,
                    slow_every=a.slow_every,
                    method="jacfwd of the protocol calls and the plant field at the target, "
                           "flow over each fast period by the matrix exponential",
                    target="q = q^d, qd = 0, held after one slow period of samples there"),
        units={"equilibrium_residual": "strain units / s^2 (max |qdd| at the target)",
               "held_drift": "generalised force (torque hold) or field units"},
        rows=rows, wall_time=wall, timings=timings, figures=figs)
    if a.json:
        print("json:", a.json)
    return rows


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


def figure(rows, path):
    """One panel per controller and hold: the spectral radius over ``h_f`` x ``m`` on a
    log colour scale (blue stable, red unstable, white at 1), each cell labelled, the
    radius-1 contour in black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import TwoSlopeNorm

    from soro_spt import plotting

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
    return plotting.save_figure(fig, path)


if __name__ == "__main__":
    main()
