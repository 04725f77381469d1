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
   with the independent oracle of :mod:`soro_spt.oracles.lagrangian`.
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
   (:mod:`soro_spt.oracles.elastica`), tip-position and tip-rotation errors
   and their observed orders in N.

The studies are :mod:`soro_spt.oracles.validation`'s. All their programs
(``validation.programs``) are compiled first, on one thread per CPU core (one
``compiling ...`` line), then the sections run under a progress bar;
compilation is most of the cost. ``--quick``: K = 6 against 16 at one bend
level, no paper-grid study, N = 1, 2 for the cantilevers, two energy
tolerances (5 programs).
No figures are written (``--out`` and ``--no-figures`` have no effect here).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

from experiments import cli, records, runtime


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
          f"relative error vs Gauss-Legendre {_reference_points()})")
    for name in [k for k in claim if isinstance(claim[k], dict)]:
        print(f"   {name:16s} M {claim[name]['M']:.1e}   qdd {claim[name]['qdd']:.1e}")


def _reference_points():
    from soro_spt.oracles import validation

    return validation.REFERENCE_POINTS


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


def compile_all(progs, workers=None):
    """Compile ``progs`` on ``workers`` threads (default: one per CPU core; XLA compiles
    outside the GIL), printing one ``compiling ...`` line with the elapsed time."""
    workers = workers or max(1, min(len(progs), os.cpu_count() or 1))
    with runtime.compiling(f"{len(progs)} programs on {workers} threads"):
        with ThreadPoolExecutor(workers) as pool:
            for f in [pool.submit(thunk) for _, thunk in progs]:
                f.result()


def _main(argv):
    ap = cli.parser("experiments.validate_model", __doc__, quick=QUICK_COST)
    args = ap.parse_args(argv)
    cli.check_writable(json_path=args.json)
    runtime.start_jax(args)
    from soro_spt.oracles import validation

    quick = args.quick
    cfg = configuration(quick)
    t0, c0 = time.perf_counter(), time.process_time()
    compile_all(validation.programs(cfg))
    timing = [{"section": "compile", "wall_time": time.perf_counter() - t0,
               "cpu_time": time.process_time() - c0}]
    sections = [
        ("quadrature", lambda: validation.quadrature_study(
            bends=cfg["bends"], points=cfg["points"], equilibrium=cfg["equilibrium_case"]),
         _print_quadrature),
        ("paper_claim", lambda: validation.paper_claim() if cfg["paper_claim"] else None, _print_claim),
        ("cantilever", lambda: validation.cantilever_table(cfg["cantilever"]), _print_cantilever),
        ("energy", lambda: validation.energy_drift(cfg["tolerances"]), _print_energy),
        ("large_deflection", lambda: validation.large_deflection_table(cfg["large_deflection"]),
         _print_large_deflection),
    ]
    results = {"quick": quick}
    with runtime.progress(len(sections), "validate_model", unit="section") as bar:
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
                           config=dict(cfg, reference_points=validation.REFERENCE_POINTS), rows=timing,
                           **{k: v for k, v in results.items() if k != "quick"})
        print(f"wrote {args.json}")
    return results


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
