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
5. **Large deflection.** The same cantilevers under a 10 N tip load
   (``F L^2 / (E J) = 4.63``, tip rotation 68 deg), N = 1, 2, 4, 8, 16:
   :func:`soro_spt.equilibrium` against the Reissner elastica
   (:mod:`soro_spt.reference.elastica`), tip-position and tip-rotation errors
   and their observed orders in N.

All programs are compiled first, on one thread per CPU core (one ``compiling
...`` line), then the sections run under a progress bar; compilation is most
of the cost. ``--quick``: K = 6 against 16 at one bend level, no paper-grid
study, N = 1, 2 for the cantilevers, two energy tolerances (5 programs).
No figures are written (``--out`` and ``--no-figures`` have no effect here).
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import soro_spt as ss  # noqa: E402

from experiments import cli, records  # noqa: E402
from soro_spt.reference import elastica  # noqa: E402
from soro_spt.reference import lagrangian as oracle  # noqa: E402
from soro_spt.reference.cases import bent_state, cantilever_arm, pcs_prediction, timoshenko  # noqa: E402,F401

REFERENCE_POINTS = 16


def _relative(a, ref):
    return float(jnp.max(jnp.abs(a - ref)) / jnp.max(jnp.abs(ref)))


def _mass_and_accel_fn(arm, q, qd):
    """``M`` and ``qdd = M^{-1} s`` (Cholesky) from one evaluation of the fast path."""
    M, s = ss.mass_and_forces(arm, q, qd)
    return M, ss.dynamics.solve_mass(M, s)


def _mass_and_accel(arm, q, qd):
    """``(M, qdd)``, compiled once per ``(N, K)`` (printing ``compiling ...`` then)."""
    out, _, _ = cli.compiled_run(_mass_and_accel_fn, arm, q, qd, key="mass_and_accel",
                                 what=f"M and qdd ({arm.num_pieces} pieces, K = {arm.quadrature_points})")
    return out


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
        q = paper_equilibrium(6)[0]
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

    M_ref, a_ref = _oracle(num_pieces, "gauss_16", q, qd)
    out = {"num_pieces": num_pieces, "bend_rad": bend}
    for name in ("trapezoid_13", "trapezoid_41"):
        M, a = _oracle(num_pieces, name, q, qd)
        out[name] = {"M": _relative(M, M_ref), "qdd": _relative(a, a_ref)}
    K = ss.arm.DEFAULT_QUADRATURE_POINTS
    M, a = _mass_and_accel(ss.paper_arm(num_pieces, quadrature_points=K), q, qd)
    out[f"gauss_{K}_code"] = {"M": _relative(M, M_ref), "qdd": _relative(a, a_ref)}
    return out


def _oracle(num_pieces, rule, q, qd, quiet=False):
    """Oracle ``(M, qdd)`` with ``rule`` = ``gauss_K`` or ``trapezoid_K`` points per piece
    (``paper`` arm, every force on), compiled once per ``(num_pieces, rule)`` (printing
    ``compiling ...`` then, unless ``quiet``)."""
    kind, K = rule.split("_")
    nodes = (oracle.gauss if kind == "gauss" else oracle.trapezoid)(int(K))
    arm = ss.paper_arm(num_pieces, quadrature_points=REFERENCE_POINTS)
    f = lambda q, qd: (oracle.mass_matrix(arm, q, nodes),  # noqa: E731
                       oracle.forward_dynamics(arm, q, qd, nodes))
    what = None if quiet else f"oracle M and qdd ({num_pieces} pieces, {kind} {K})"
    return cli.compiled_run(f, q, qd, key=("oracle", num_pieces, rule), what=what)[0]


@eqx.filter_jit
def _equilibrium_and_tip(arm):
    q, info = ss.equilibrium(arm, throw=False, return_info=True)
    return q, info, ss.tip_pose(arm, q)


def solve_equilibrium(arm):
    """:func:`soro_spt.equilibrium` with its diagnostics and the tip pose, ``(q, info, g(L))``,
    as one compiled program per arm structure."""
    q, info, g = jax.block_until_ready(_equilibrium_and_tip(arm))
    if not bool(info.converged):
        raise RuntimeError(f"equilibrium of the {arm.num_pieces}-piece arm did not converge: load "
                           f"fraction {float(info.load_fraction):.3g}, residual {float(info.residual):.2e}")
    return q, info, g


def paper_equilibrium(num_pieces=6):
    """Static equilibrium of the ``paper`` arm (gravity + buoyancy + 10 N tip load): ``(q, info, g(L))``."""
    return solve_equilibrium(ss.paper_arm(num_pieces))


def cantilever_table(pieces=(1, 2, 4, 8, 16), length=2.0, force=1e-3):
    rows = []
    for N in pieces:
        arm = cantilever_arm(N, length, force)
        q, info, g = solve_equilibrium(arm)
        y = float(g[1, 3])
        ref = timoshenko(arm)
        rows.append({"N": N, "deflection": y, "timoshenko": ref, "rel_error": (y - ref) / ref,
                     "pcs_linear": pcs_prediction(arm), "residual": float(info.force_residual)})
    for prev, row in zip(rows, rows[1:]):
        row["order"] = math.log(abs(prev["rel_error"] / row["rel_error"])) / math.log(
            row["N"] / prev["N"])
    return {"length": length, "force": force, "rows": rows}


def large_deflection_table(pieces=(1, 2, 4, 8, 16), length=2.0, force=10.0):
    """PCS static tip under a large dead tip load against the Reissner elastica.

    ``dcm`` material, gravity off, ``length`` in N equal pieces, tip load ``force`` along
    base +y (perpendicular to the undeformed axis). PCS: :func:`soro_spt.equilibrium`;
    reference: :func:`soro_spt.reference.elastica.for_arm` (shooting on the continuum
    rod, same stiffnesses). Errors: tip position ``|p_PCS(L) - p(L)|`` (m) and tip
    rotation ``theta_PCS(L) - theta(L)`` (rad); observed order between consecutive rows
    ``log(e_prev / e) / log(N / N_prev)``.
    """
    probe = cantilever_arm(1, length, force)
    ref = elastica.for_arm(probe)
    EJ = float(probe.young) * math.pi * float(probe.radius) ** 4 / 4
    rows = []
    for N in pieces:
        arm = cantilever_arm(N, length, force)
        q, info, g = solve_equilibrium(arm)
        g = np.asarray(g)
        x, y, rot = float(g[0, 3]), float(g[1, 3]), math.atan2(g[1, 0], g[0, 0])
        err = math.hypot(x - ref.tip[0], y - ref.tip[1])
        rows.append({"N": N, "tip_x": x, "tip_y": y, "rotation": rot, "position_error": err,
                     "relative_error": err / length, "rotation_error": rot - ref.rotation,
                     "residual": float(info.residual), "newton_solves": int(info.attempts),
                     "load_steps": int(info.load_steps), "newton_steps": int(info.newton_steps)})
    for prev, row in zip(rows, rows[1:]):
        r = math.log(row["N"] / prev["N"])
        row["order"] = math.log(prev["position_error"] / row["position_error"]) / r
        row["rotation_order"] = math.log(abs(prev["rotation_error"] / row["rotation_error"])) / r
    return {"length": length, "force": force, "load_parameter": force * length**2 / EJ,
            "elastica": {"tip_x": ref.tip[0], "tip_y": ref.tip[1], "rotation": ref.rotation,
                         "rotation_deg": math.degrees(ref.rotation), "base_moment": ref.base_moment,
                         "error_estimate": ref.error, "rk4_steps": ref.steps},
            "rows": rows}


def energy_drift(tolerances=(1e-7, 1e-8, 1e-10), t1=2.0, num_pieces=2, seed=1):
    """Max energy drift ``|E(t) - E(0)|`` over ``[0, t1]`` relative to ``max_t T(t)``.

    The conservative ``paper`` arm (no viscosity, no drag; gravity, buoyancy and
    tip load on) from :func:`bent_state` with bend 0.5 rad. The kinetic energy is
    the scale because the total has an arbitrary gravity zero.
    """
    arm = _energy_arm(num_pieces)
    q0, qd0 = bent_state(arm, 0.5, seed)
    rows = []
    for tol in tolerances:
        (E, T, steps), _, _ = cli.compiled_run(_energy_run, arm, q0, qd0, jnp.asarray(tol), t1,
                                               key=("energy", t1), what=f"Dopri5 energy run ({num_pieces} pieces)")
        rows.append({"tol": tol, "drift": float(jnp.max(jnp.abs(E - E[0])) / jnp.max(T)),
                     "steps": int(steps), "E0": float(E[0]), "T_max": float(jnp.max(T))})
    return {"num_pieces": num_pieces, "t1": t1, "rows": rows}


def _energy_arm(num_pieces):
    return ss.paper_arm(num_pieces, viscosity=0.0, drag_normal=0.0, drag_tangent=0.0)


def _energy_run(arm, q0, qd0, tol, t1):
    """Dopri5 over ``[0, t1]`` (``t1`` static); energy and kinetic energy at 81 samples."""
    rhs = lambda t, y, arm: (y[1], ss.forward_dynamics(arm, y[0], y[1]))  # noqa: E731
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Dopri5(), 0.0, t1, 1e-3, (q0, qd0), args=arm,
        stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, t1, 81)), max_steps=200_000)
    q, qd = sol.ys
    T = jax.vmap(ss.kinetic_energy, (None, 0, 0))(arm, q, qd)
    V = jax.vmap(ss.potential_energy, (None, 0))(arm, q)
    return T + V, T, sol.stats["num_accepted_steps"]


def _print_quadrature(study):
    print(f"\n1. Quadrature convergence (paper arm, relative error of M / qdd vs "
          f"K = {study['reference_points']} Gauss-Legendre points per piece)")
    print("    K  " + "".join(f"{c:>24s}" for c in study["cases"]))
    for i, K in enumerate(study["points"]):
        cells = "".join(f"       {study['M'][c][i]:.1e} / {study['qdd'][c][i]:.1e}"
                        for c in study["cases"])
        print(f"   {K:2d}  {cells}")


QUICK_COST = ("reduced run, 5 programs: quadrature K = 6 vs 16 at one bend level, no "
              "paper-grid study, cantilevers with N = 1, 2 pieces, two energy tolerances. Its cost is "
              "compilation, on every core; the full run compiles 28 programs.")


def _print_claim(claim):
    if claim is None:
        print("\n2. Paper's grids: not run with --quick")
        return
    print(f"\n2. Paper's grids ({claim['num_pieces']} pieces, bend {claim['bend_rad']} rad; "
          f"relative error vs Gauss-Legendre {REFERENCE_POINTS})")
    for name in [k for k in claim if isinstance(claim[k], dict)]:
        print(f"   {name:16s} M {claim[name]['M']:.1e}   qdd {claim[name]['qdd']:.1e}")


def _print_cantilever(cant):
    print(f"\n3. Cantilever, L = {cant['length']} m, F = {cant['force']} N (dcm material, gravity off)")
    print("    N   deflection (m)   Timoshenko (m)   rel. error   order   PCS linear (m)   |s|")
    for r in cant["rows"]:
        order = f"{r['order']:5.2f}" if "order" in r else "    -"
        print(f"   {r['N']:2d}   {r['deflection']:.9e}  {r['timoshenko']:.9e}  {r['rel_error']:+.3e}"
              f"   {order}   {r['pcs_linear']:.9e}  {r['residual']:.0e}")


def _print_energy(en):
    print(f"\n4. Energy drift, {en['num_pieces']}-piece paper arm, no viscosity/drag, "
          f"gravity + tip load, {en['t1']} s, Dopri5 (E0 = {en['rows'][0]['E0']:.4g} J, "
          f"max T = {en['rows'][0]['T_max']:.4g} J)")
    for r in en["rows"]:
        print(f"   rtol = atol = {r['tol']:.0e}: max |E - E0| / max T = {r['drift']:.2e} "
              f"({r['steps']} steps)")


def _print_large_deflection(ld):
    e = ld["elastica"]
    print(f"\n5. Large deflection, L = {ld['length']} m, F = {ld['force']} N "
          f"(F L^2/(E J) = {ld['load_parameter']:.3f}; dcm material, gravity off)")
    print(f"   Reissner elastica: tip ({e['tip_x']:.12f}, {e['tip_y']:.12f}) m, rotation "
          f"{e['rotation']:.12f} rad = {e['rotation_deg']:.4f} deg (error estimate {e['error_estimate']:.0e})")
    print("    N   tip x (m)      tip y (m)      |dp| (m)    |dp|/L     order  d(theta) (rad)  order"
          "  Newton solves / steps")
    for r in ld["rows"]:
        o = f"{r['order']:5.2f}" if "order" in r else "    -"
        ro = f"{r['rotation_order']:5.2f}" if "rotation_order" in r else "    -"
        print(f"   {r['N']:2d}   {r['tip_x']:.9f}  {r['tip_y']:.9f}  {r['position_error']:.3e}  "
              f"{r['relative_error']:.3e}  {o}  {r['rotation_error']:+.3e}     {ro}  "
              f"{r['newton_solves']} / {r['newton_steps']}")


def configuration(quick):
    """What each section runs: the full study, or the ``--quick`` one."""
    if quick:
        return dict(bends=(1.0,), points=(6,), equilibrium_case=False, paper_claim=False,
                    cantilever=(1, 2), tolerances=(1e-7, 1e-10), large_deflection=(1, 2))
    return dict(bends=(0.5, 1.0, 2.0), points=tuple(range(1, 9)), equilibrium_case=True,
                paper_claim=True, cantilever=(1, 2, 4, 8, 16), tolerances=(1e-7, 1e-8, 1e-10),
                large_deflection=(1, 2, 4, 8, 16))


def programs(cfg):
    """``(label, thunk)`` per compiled program of a run; each thunk compiles (and runs once)
    so that the sections find it in the caches (``cli.compiled_run``, ``eqx.filter_jit``)."""
    out = []
    for N in sorted(set(cfg["cantilever"]) | set(cfg["large_deflection"])):  # longest first
        out.append((f"equilibrium N={N}", lambda N=N: solve_equilibrium(cantilever_arm(N))))
    if cfg["equilibrium_case"]:
        out.append(("equilibrium paper N=6", lambda: solve_equilibrium(ss.paper_arm(6))))
    arm = _energy_arm(2)
    q0, qd0 = bent_state(arm, 0.5, 1)
    out.append(("energy", lambda: cli.compiled_run(_energy_run, arm, q0, qd0, jnp.asarray(1e-7), 2.0,
                                                   key=("energy", 2.0))))
    if cfg["paper_claim"]:
        q, qd = bent_state(ss.paper_arm(3), 1.0)
        for rule in ("gauss_16", "trapezoid_13", "trapezoid_41"):
            out.append((f"oracle {rule}", lambda rule=rule, q=q, qd=qd: _oracle(3, rule, q, qd, quiet=True)))
    for N in (3, 6) if cfg["equilibrium_case"] else (3,):
        q, qd = bent_state(ss.paper_arm(N), 1.0)
        for K in sorted(set(cfg["points"]) | {REFERENCE_POINTS}):
            a = ss.paper_arm(N, quadrature_points=K)
            out.append((f"M, qdd N={N} K={K}", lambda a=a, q=q, qd=qd: cli.compiled_run(
                _mass_and_accel_fn, a, q, qd, key="mass_and_accel")))
    return out


def compile_all(progs, workers=None):
    """Compile ``progs`` on ``workers`` threads (default: one per CPU core; XLA compiles
    outside the GIL), printing one ``compiling ...`` line with the elapsed time."""
    workers = workers or max(1, min(len(progs), os.cpu_count() or 1))
    with cli.compiling(f"{len(progs)} programs on {workers} threads"):
        with ThreadPoolExecutor(workers) as pool:
            for f in [pool.submit(thunk) for _, thunk in progs]:
                f.result()


def _main(argv):
    ap = cli.parser("experiments.validate_model", __doc__, quick=QUICK_COST)
    args = ap.parse_args(argv)
    cli.check_writable(json_path=args.json)
    cli.start_jax(args)
    quick = args.quick
    cfg = configuration(quick)
    t0, c0 = time.perf_counter(), time.process_time()
    compile_all(programs(cfg))
    timing = [{"section": "compile", "wall_time": time.perf_counter() - t0,
               "cpu_time": time.process_time() - c0}]
    sections = [
        ("quadrature", lambda: quadrature_study(bends=cfg["bends"], points=cfg["points"],
                                                equilibrium=cfg["equilibrium_case"]), _print_quadrature),
        ("paper_claim", lambda: paper_claim() if cfg["paper_claim"] else None, _print_claim),
        ("cantilever", lambda: cantilever_table(cfg["cantilever"]), _print_cantilever),
        ("energy", lambda: energy_drift(cfg["tolerances"]), _print_energy),
        ("large_deflection", lambda: large_deflection_table(cfg["large_deflection"]),
         _print_large_deflection),
    ]
    results = {"quick": quick}
    with cli.progress(len(sections), "validate_model", unit="section") as bar:
        for name, run, show in sections:
            bar.set_postfix_str(name)
            t, c = time.perf_counter(), time.process_time()
            results[name] = run()
            timing.append({"section": name, "wall_time": time.perf_counter() - t,
                           "cpu_time": time.process_time() - c})
            bar.update()
            show(results[name])
    results["wall_s"] = time.perf_counter() - t0
    print("\n" + cli.table(timing, [("section", "section"), ("wall_time", "wall (s)"),
                                   ("cpu_time", "CPU (s)")]))
    print(f"total {results['wall_s']:.0f} s wall ({os.cpu_count()} CPU cores)")
    if args.json:
        records.write_json(args.json, experiment="validate_model",
                           command=records.command_line("experiments.validate_model", argv),
                           config=dict(cfg, reference_points=REFERENCE_POINTS), rows=timing,
                           **{k: v for k, v in results.items() if k != "quick"})
        print(f"wrote {args.json}")
    return results


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
