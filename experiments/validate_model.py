r"""Validation studies of the PCS model core (docs/model.md, "Validation").

    python -m experiments.validate_model [--quick] [--json PATH]

Prints and (with ``--json``) saves:

1. **Quadrature convergence.** Relative error of ``M`` and ``qdd`` with
   ``K = 1..8`` Gauss-Legendre points per piece against ``K = 16``, at bent
   random states of the 3-piece ``paper`` arm (bend angle per piece 0.5, 1,
   2 rad, 10 % shear/stretch, random rates; gravity, buoyancy, drag, viscosity
   and the 10 N tip load on), and at the 6-piece ``paper`` arm's static
   equilibrium with random rates.
2. **The paper's discretisation claim.** Trapezoid rules with 13 and 41 points
   per piece (the paper's SPT and PD grids) against converged Gauss-Legendre,
   with the independent oracle of :mod:`soro_spt.reference.lagrangian`.
3. **Small-load cantilever.** ``dcm``-preset material, gravity off, total
   length 2 m in N = 1, 2, 4, 8, 16 equal pieces, tip load 1 mN along base +y:
   static tip deflection against Timoshenko ``F L^3/(3 E J) + F L/(G A)``,
   the observed convergence order, and the PCS prediction
   ``F/(E J) (L^3/3 - L^3/(12 N^2)) + F L/(G A)`` (piecewise-constant strain
   integrates the bending moment with the midpoint rule).
4. **Energy conservation.** 2-piece ``paper`` arm without viscosity or drag,
   gravity and tip load on, from a bent moving state: energy drift over 2 s
   (relative to the largest kinetic energy) with Dopri5 at rtol = atol = 1e-7,
   1e-8, 1e-10.

``--quick`` runs a reduced version (one bend level, no equilibrium, N up
to 8, two tolerances). Compilation dominates the run time.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import soro_spt as ss  # noqa: E402

from soro_spt.reference import lagrangian as oracle  # noqa: E402
from soro_spt.reference.cases import bent_state, cantilever_arm, pcs_prediction, timoshenko  # noqa: E402,F401

REFERENCE_POINTS = 16


def _relative(a, ref):
    return float(jnp.max(jnp.abs(a - ref)) / jnp.max(jnp.abs(ref)))


@eqx.filter_jit
def _mass_and_accel(arm, q, qd):
    M, s = ss.mass_and_forces(arm, q, qd)
    return M, ss.forward_dynamics(arm, q, qd)


def quadrature_study(num_pieces=3, bends=(0.5, 1.0, 2.0), points=tuple(range(1, 9)), seed=0,
                     equilibrium=False):
    """Relative errors of ``M`` and ``qdd`` per ``K`` against ``K = 16``.

    One column per bend level (``num_pieces``-piece ``paper`` arm, :func:`bent_state`)
    and, with ``equilibrium``, one at the 6-piece ``paper`` arm's static
    equilibrium with random rates ``qd ~ N(0, 0.5^2)`` (its first piece is bent by
    1.47 rad, the others by < 0.1 rad).
    """
    cases = []
    for bend in bends:
        arm = ss.paper_arm(num_pieces)
        cases.append((f"bend {bend} rad", num_pieces, *bent_state(arm, bend, seed)))
    if equilibrium:
        q, _ = paper_equilibrium(6)
        qd = 0.5 * jnp.asarray(np.random.default_rng(seed).normal(size=q.shape))
        cases.append(("paper equilibrium N=6", 6, q, qd))
    out = {"points": list(points), "reference_points": REFERENCE_POINTS,
           "cases": [c[0] for c in cases], "num_pieces": [c[1] for c in cases], "M": {}, "qdd": {}}
    for label, N, q, qd in cases:
        M_ref, a_ref = _mass_and_accel(ss.paper_arm(N, quadrature_points=REFERENCE_POINTS), q, qd)
        errs = [(_relative(M, M_ref), _relative(a, a_ref))
                for M, a in (_mass_and_accel(ss.paper_arm(N, quadrature_points=K), q, qd)
                             for K in points)]
        out["M"][label] = [e[0] for e in errs]
        out["qdd"][label] = [e[1] for e in errs]
    return out


def paper_claim(num_pieces=3, bend=1.0, seed=0):
    """Trapezoid 13 / 41 points per piece vs converged Gauss-Legendre (oracle), and GL-K (code)."""
    arm = ss.paper_arm(num_pieces, quadrature_points=REFERENCE_POINTS)
    q, qd = bent_state(arm, bend, seed)

    def both(rule):
        f = jax.jit(lambda q, qd: (oracle.mass_matrix(arm, q, rule),
                                   oracle.forward_dynamics(arm, q, qd, rule)))
        return f(q, qd)

    M_ref, a_ref = both(oracle.gauss(REFERENCE_POINTS))
    out = {"num_pieces": num_pieces, "bend_rad": bend}
    for name, rule in (("trapezoid_13", oracle.trapezoid(13)), ("trapezoid_41", oracle.trapezoid(41))):
        M, a = both(rule)
        out[name] = {"M": _relative(M, M_ref), "qdd": _relative(a, a_ref)}
    K = ss.arm.DEFAULT_QUADRATURE_POINTS
    M, a = _mass_and_accel(ss.paper_arm(num_pieces, quadrature_points=K), q, qd)
    out[f"gauss_{K}_code"] = {"M": _relative(M, M_ref), "qdd": _relative(a, a_ref)}
    return out


@eqx.filter_jit
def _newton(arm, q, iterations):
    qd = jnp.zeros(arm.dof)
    f = lambda q: ss.noncontrol_forces(arm, q, qd)  # noqa: E731
    step = lambda i, q: q - jnp.linalg.solve(jax.jacfwd(f)(q), f(q))  # noqa: E731
    q = jax.lax.fori_loop(0, iterations, step, q)
    return q, jnp.max(jnp.abs(f(q)))


def static_equilibrium(arm, q0=None, iterations=8, load_steps=1):
    """Solve ``s(q, 0) = 0`` by Newton's method (Jacobian by ``jax.jacfwd``).

    With ``load_steps > 1`` the gravity and tip loads are ramped up in that many
    equal steps (continuation, for large deflections); ``arm`` is a traced
    argument, so every step reuses one compilation.

    **Returns:** ``(q, residual)`` with ``residual = max |s(q, 0)|`` (N or N m).
    """
    q = ss.rest_strain(arm) if q0 is None else q0
    for lam in np.arange(1, load_steps + 1) / load_steps:
        loaded = eqx.tree_at(lambda a: (a.gravity, a.tip_force), arm,
                             (lam * arm.gravity, lam * arm.tip_force))
        q, residual = _newton(loaded, q, iterations)
    return q, residual


def paper_equilibrium(num_pieces=6):
    """Static equilibrium of the ``paper`` arm (gravity + buoyancy + 10 N tip load)."""
    return static_equilibrium(ss.paper_arm(num_pieces), iterations=15, load_steps=20)


def cantilever_table(pieces=(1, 2, 4, 8, 16), length=2.0, force=1e-3):
    rows = []
    for N in pieces:
        arm = cantilever_arm(N, length, force)
        q, residual = static_equilibrium(arm)
        y = float(ss.tip_pose(arm, q)[1, 3])
        ref = timoshenko(arm)
        rows.append({"N": N, "deflection": y, "timoshenko": ref, "rel_error": (y - ref) / ref,
                     "pcs_linear": pcs_prediction(arm), "residual": float(residual)})
    for prev, row in zip(rows, rows[1:]):
        row["order"] = math.log(abs(prev["rel_error"] / row["rel_error"])) / math.log(
            row["N"] / prev["N"])
    return {"length": length, "force": force, "rows": rows}


def energy_drift(tolerances=(1e-7, 1e-8, 1e-10), t1=2.0, num_pieces=2, seed=1):
    """Max energy drift ``|E(t) - E(0)|`` over ``[0, t1]`` relative to ``max_t T(t)``.

    The conservative ``paper`` arm (no viscosity, no drag; gravity, buoyancy and
    tip load on) from :func:`bent_state` with bend 0.5 rad. The kinetic energy is
    the scale because the total has an arbitrary gravity zero.
    """
    arm = ss.paper_arm(num_pieces, viscosity=0.0, drag_normal=0.0, drag_tangent=0.0)
    q0, qd0 = bent_state(arm, 0.5, seed)

    @eqx.filter_jit
    def run(arm, tol):
        rhs = lambda t, y, arm: (y[1], ss.forward_dynamics(arm, y[0], y[1]))  # noqa: E731
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs), diffrax.Dopri5(), 0.0, t1, 1e-3, (q0, qd0), args=arm,
            stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
            saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, t1, 81)), max_steps=200_000)
        q, qd = sol.ys
        E = jax.vmap(ss.energy, (None, 0, 0))(arm, q, qd)
        T = jax.vmap(ss.kinetic_energy, (None, 0, 0))(arm, q, qd)
        return E, T, sol.stats["num_accepted_steps"]

    rows = []
    for tol in tolerances:
        E, T, steps = run(arm, jnp.asarray(tol))
        rows.append({"tol": tol, "drift": float(jnp.max(jnp.abs(E - E[0])) / jnp.max(T)),
                     "steps": int(steps), "E0": float(E[0]), "T_max": float(jnp.max(T))})
    return {"num_pieces": num_pieces, "t1": t1, "rows": rows}


def _print_quadrature(study):
    print(f"\n1. Quadrature convergence (paper arm, relative error of M / qdd vs "
          f"K = {study['reference_points']} Gauss-Legendre points per piece)")
    print("    K  " + "".join(f"{c:>24s}" for c in study["cases"]))
    for i, K in enumerate(study["points"]):
        cells = "".join(f"       {study['M'][c][i]:.1e} / {study['qdd'][c][i]:.1e}"
                        for c in study["cases"])
        print(f"   {K:2d}  {cells}")


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m experiments.validate_model",
        description="Quadrature convergence, the paper's grid claim, the small-load cantilever "
                    "and energy conservation of the PCS model (docs/model.md).")
    parser.add_argument("--quick", action="store_true",
                        help="reduced study: one bend level, no equilibrium case, N <= 8, two tolerances")
    parser.add_argument("--json", metavar="PATH", help="write all results to this JSON file")
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    results = {"quick": args.quick}
    bends = (1.0,) if args.quick else (0.5, 1.0, 2.0)
    results["quadrature"] = study = quadrature_study(bends=bends, equilibrium=not args.quick)
    _print_quadrature(study)

    results["paper_claim"] = claim = paper_claim()
    print(f"\n2. Paper's grids ({claim['num_pieces']} pieces, bend {claim['bend_rad']} rad; "
          f"relative error vs Gauss-Legendre {REFERENCE_POINTS})")
    for name in [k for k in claim if isinstance(claim[k], dict)]:
        print(f"   {name:16s} M {claim[name]['M']:.1e}   qdd {claim[name]['qdd']:.1e}")

    results["cantilever"] = cant = cantilever_table((1, 2, 4, 8) if args.quick else (1, 2, 4, 8, 16))
    print(f"\n3. Cantilever, L = {cant['length']} m, F = {cant['force']} N (dcm material, gravity off)")
    print("    N   deflection (m)   Timoshenko (m)   rel. error   order   PCS linear (m)   |s|")
    for r in cant["rows"]:
        order = f"{r['order']:5.2f}" if "order" in r else "    -"
        print(f"   {r['N']:2d}   {r['deflection']:.9e}  {r['timoshenko']:.9e}  {r['rel_error']:+.3e}"
              f"   {order}   {r['pcs_linear']:.9e}  {r['residual']:.0e}")

    tols = (1e-7, 1e-10) if args.quick else (1e-7, 1e-8, 1e-10)
    results["energy"] = en = energy_drift(tols)
    print(f"\n4. Energy drift, {en['num_pieces']}-piece paper arm, no viscosity/drag, "
          f"gravity + tip load, {en['t1']} s, Dopri5 (E0 = {en['rows'][0]['E0']:.4g} J, "
          f"max T = {en['rows'][0]['T_max']:.4g} J)")
    for r in en["rows"]:
        print(f"   rtol = atol = {r['tol']:.0e}: max |E - E0| / max T = {r['drift']:.2e} "
              f"({r['steps']} steps)")

    results["wall_s"] = time.perf_counter() - t0
    print(f"\n({results['wall_s']:.0f} s)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
        print(f"wrote {args.json}")
    return results


if __name__ == "__main__":
    main()
