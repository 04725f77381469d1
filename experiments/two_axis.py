"""The paper's experiment 1: two-axis strain regulation of a 6-piece arm.

6 pieces (paper arm: 2 m, r = 0.1 m, underwater, 10 N tip load along base +y),
4 proximal fast / 2 distal slow, Kp = 5, Kd = 0.5, xi^d = [0, 0, 0, 1, 0.5, 0] on
every piece, from the straight rod at rest (experiments/paper.py). The controller
(--controller, soro_spt.control.registry; default the multi-rate SPT law,
h_f = 0.01 s, h_s = 0.1 s) runs on the full plant and, for a controller with a
fast/slow partition, on the paper's decomposed scheme. --model gives the
controller a wrong arm (the plant stays the paper's). The digital loop: --noise
Q_STD,QD_STD (--noise-seed), --delay S (whole fast periods) and --u-max U (torque
saturation) act on what the controller samples and writes (--hold torque: a digital one).

    python -m experiments.two_axis --quick
    python -m experiments.two_axis --controller pd --hold torque --t1 4
    python -m experiments.two_axis --quick --model young=108.9e3 tip_force=0,9,0
    python -m experiments.two_axis --quick --hold torque --delay 0.02 --noise 1e-4,1e-3

Prints one row per plant (status, settling time, final error, peak torque, steps,
compile and run time); --json writes them (docs/results.md); figures in --out:
strains.png (strains and strain rates per piece), backbone.png, lyapunov.png,
error.png. Settling: inside 2 % of the initial error until the end, for >= 2 s.
"""

from __future__ import annotations

import os
import time

from experiments import cli, digital, paper, records, runtime

NAME = "two_axis"
CONFIG = paper.EXPERIMENT_1
#: --quick: the same arm, gains and horizon, a coarser fast period (h_f = 0.02 s,
#: h_s = 0.1 s), the full plant only.
QUICK = dict(CONFIG, h_fast=0.02, slow_every=5)
PLANTS = ("full", "decomposed")
#: Integrator settings of every run (per fast period).
SOLVER = dict(rtol=1e-6, atol=1e-8, max_steps=4096)
QUICK_COST = "the full plant only, h_f = 0.02 s (its cost is mostly compilation)"


def arguments(name: str, doc: str, quick_cost: str = QUICK_COST):
    ap = cli.parser(f"experiments.{name}", doc, quick=quick_cost)
    ap.add_argument("--controller", choices=cli.CONTROLLER_NAMES, default="spt",
                    help="the control law (soro_spt.control.registry; default %(default)s)")
    ap.add_argument("--hold", choices=["acceleration", "torque"], default="acceleration",
                    help="what the sampler holds between samples (docs/controllers.md)")
    ap.add_argument("--t1", type=cli.positive, default=None, metavar="S",
                    help="horizon, s (a whole number of slow periods; default 10)")
    ap.add_argument("--h-fast", type=cli.positive, default=None, metavar="S",
                    help="fast period, s (default 0.01; --quick 0.02)")
    ap.add_argument("--slow-every", type=cli.positive_int, default=None, metavar="M",
                    help="slow period in fast periods, h_s = M h_f (default 10; --quick 5)")
    ap.add_argument("--kp", type=cli.positive, default=None, help="fast-layer / PD gain Kp")
    ap.add_argument("--kd", type=cli.positive, default=None, help="fast-layer / PD gain Kd")
    ap.add_argument("--strain", type=cli.finite, nargs=6, default=None,
                    metavar=("KX", "KY", "KZ", "EX", "EY", "EZ"),
                    help="set point on every piece: curvatures (rad/m), stretch and shears (1)")
    ap.add_argument("--model", nargs="+", default=[], metavar="KEY=VALUE",
                    help="the controller's arm differs from the plant: paper_arm overrides, "
                         "a number or a comma-separated vector (young=108.9e3 tip_force=0,9,0)")
    digital.add_digital(ap)
    return ap


def model_keys() -> set:
    """The ``paper_arm`` overrides ``--model`` accepts (the Arm's physical fields)."""
    import dataclasses

    import soro_spt

    return {f.name for f in dataclasses.fields(soro_spt.Arm)} - {"num_pieces",
                                                                 "quadrature_points"}


def build(cfg: dict, controller: str = "spt", model: dict | None = None):
    """``(arm, controller, reference, model_arm)`` of ``cfg``; ``model``: ``paper_arm``
    overrides for the controller's arm (``None``: the exact model). Raises ``CliError``
    or the library's ``ValueError`` for a value it rejects; compiles nothing."""
    import soro_spt


    arm, partition, ref = paper.setup(cfg)
    ctrl = paper.controller(controller, cfg, partition)
    model_arm = None
    if model:
        keys = model_keys()
        unknown = sorted(set(model) - keys)
        if unknown:
            raise cli.CliError(f"--model: unknown key {unknown[0]!r} (one of "
                               f"{', '.join(sorted(keys))})")
        try:
            model_arm = soro_spt.paper_arm(cfg["pieces"], **model)
        except ValueError as err:
            raise cli.CliError(f"--model: {err}") from None
    return arm, ctrl, ref, model_arm


def plants_for(ctrl, quick: bool = False):
    """The full plant, and the decomposed one for a controller with a partition and a
    fast/slow coupling (SPT, computed torque)."""
    if quick or not ctrl.decomposable:
        return ("full",)
    return PLANTS


def simulate_row(arm, ctrl, ref, model_arm, cfg, *, plant="full", hold="acceleration",
                 what=None, labels=None, noise=None, floor=0.0, **solver):
    """``soro_spt.simulate`` (``throw=False``) and the run's measures, compiled ahead of
    time as one executable (kept per configuration) and timed: ``(sol, row)``.
    ``noise``: a ``soro_spt.Noise`` (an argument of the executable: any seed and level
    share it); ``floor``: the settling rule's noise floor (strain; an argument too);
    ``solver``: simulate's other keywords (tolerances, ``delay``, ``u_max``)."""
    import jax.numpy as jnp

    import soro_spt

    kw = dict(SOLVER, **solver)
    kw.update(t1=cfg["t1"], h_fast=cfg["h_fast"], slow_every=cfg["slow_every"], plant=plant,
              hold=hold)

    def go(arm, ctrl, ref, model, noise, floor):
        sol = soro_spt.simulate(arm, ctrl, ref, throw=False, model=model, noise=noise, **kw)
        return sol, records.metrics(sol, ref, floor=floor)

    (sol, measured), c, r = runtime.compiled_run(go, arm, ctrl, ref, model_arm, noise,
                                             jnp.asarray(float(floor)), what=what,
                                             key=("simulate", tuple(sorted(kw.items()))))
    return sol, records.run_row(sol, ref, c, r, measured=measured, **(labels or {}))


def run(cfg, plants=PLANTS, hold="acceleration", model=None, controller="spt", **solver):
    """Simulate ``cfg`` on each plant: ``(arm, ctrl, reference, {plant: (sol, row)})``."""
    arm, ctrl, ref, model_arm = build(cfg, controller, model)
    out = {plant: simulate_row(arm, ctrl, ref, model_arm, cfg, plant=plant, hold=hold,
                               labels=dict(controller=controller, plant=plant, hold=hold),
                               **solver)
           for plant in plants}
    return arm, ctrl, ref, out


COLUMNS = [("plant", "plant"), ("outcome", "status"), ("settling_time", "settling (s)"),
           ("final_error", "final error"), ("peak_torque", "peak |u|"),
           ("integrator_steps", "steps"), ("compile_time", "compile (s)"),
           ("run_time", "run (s)")]


def outcome(row) -> str:
    if row["status"] != 0:
        return f"failed at {cli.fmt(row.get('failure_time'))} s"
    return "ok" if row["settling_time"] is not None else "ok, not settled"


def figures(name, cfg, arm, ctrl, ref, results, a):
    import numpy as np

    from soro_spt import measures, plotting

    sol = results["full"][0] if "full" in results else next(iter(results.values()))[0]
    partition = getattr(ctrl, "partition", None)
    split = (f" ({partition.num_fast} fast / {partition.num_slow} slow)"
             if partition is not None else "")
    t = (f"{name}: {a.controller.upper()}, {cfg['pieces']} pieces{split}, {a.hold} hold"
         + (", wrong model" if a.model else ""))
    out = [plotting.strain_histories(sol, ref, os.path.join(a.out, "strains.png"),
                                     partition=partition, title=t),
           plotting.backbone_snapshots(arm, sol, os.path.join(a.out, "backbone.png"),
                                       reference=ref, title=t)]
    if sol.Sigma is not None:
        label = (r"$V = \frac{1}{2}\dot e^T M \dot e + \frac{1}{2} e^T (K_p + K) e$ (PD)"
                 if a.controller == "pd" else None)
        out.append(plotting.lyapunov_histories(sol, os.path.join(a.out, "lyapunov.png"),
                                               title=t, lam=getattr(ctrl, "lam", None),
                                               label=label,
                                               ylabel="V (J)" if a.controller == "pd" else None))
    curves = {f"{p} plant": (s.ts, measures.strain_error(s, ref))
              for p, (s, _) in results.items()}
    fails = {f"{p} plant": row["failure_time"] for p, (_, row) in results.items()
             if row["status"] != 0}
    settled = {f"{p} plant": row["settling_time"] for p, (_, row) in results.items()
               if row["settling_time"] is not None}
    band = records.SETTLING_BAND * float(np.abs(np.asarray(ref.q) - np.asarray(sol.q[0])).max())
    out.append(plotting.error_histories(curves, os.path.join(a.out, "error.png"), band=band,
                                        title=t, failures=fails, settling=settled))
    return out


def main(argv=None, name=NAME, config=CONFIG, quick=QUICK, doc=__doc__, quick_cost=QUICK_COST):
    return cli.main(lambda argv: _main(argv, name, config, quick, doc, quick_cost), argv)


def _main(argv, name, config, quick, doc, quick_cost):
    a = arguments(name, doc, quick_cost).parse_args(argv)
    cfg = dict(quick if a.quick else config)
    for key in ("t1", "h_fast", "slow_every", "kp", "kd"):
        if getattr(a, key) is not None:
            cfg[key] = getattr(a, key)
    if a.strain is not None:
        cfg["strain"] = tuple(a.strain)
    model = cli.key_values(a.model)
    cli.check_schedule(cfg["t1"], cfg["h_fast"], cfg["slow_every"])
    digital.check_digital(a, h_fast=cfg["h_fast"], t1=cfg["t1"])
    cli.check_writable(json_path=a.json, folders=() if a.no_figures else (a.out,))
    jax = runtime.start_jax(a)
    t0 = time.perf_counter()
    arm, ctrl, ref, model_arm = build(cfg, a.controller, model)
    loop_kw = digital.digital_kwargs(a)
    results = {plant: simulate_row(arm, ctrl, ref, model_arm, cfg, plant=plant, hold=a.hold,
                                   what=f"{a.controller.upper()} on the {plant} plant",
                                   labels=dict(controller=a.controller, plant=plant,
                                               hold=a.hold),
                                   floor=digital.settling_floor(a), **loop_kw)
               for plant in plants_for(ctrl, a.quick)}
    rows = [row for _, row in results.values()]
    print()
    print(cli.table([dict(r, outcome=outcome(r)) for r in rows], COLUMNS))
    extra = {}
    if "full" in results and "decomposed" in results:
        from soro_spt.analysis import plant_deviation

        dev = plant_deviation(results["full"][0], results["decomposed"][0], cfg["slow_every"])
        extra["decomposed_vs_full"] = dev
        print(f"decomposed vs full plant: max |q_dec - q_full| = "
              f"{cli.fmt(dev['max_abs_strain_deviation'])} (at slow samples "
              f"{cli.fmt(dev['max_abs_deviation_at_slow_samples'])}, final "
              f"{cli.fmt(dev['final_deviation'])})")
    figs = [] if a.no_figures else figures(name, cfg, arm, ctrl, ref, results, a)
    if figs:
        print("figures:", ", ".join(figs))
    total = time.perf_counter() - t0
    print(f"total {cli.fmt(total)} s on {jax.devices()[0].platform} ({os.cpu_count()} CPUs)")
    config_out = dict(cfg, controller=a.controller, hold=a.hold, arm="paper", model=model,
                      **digital.digital_config(a),
                      settling=dict(band=records.SETTLING_BAND,
                                    min_dwell=records.SETTLING_MIN_DWELL,
                                    floor_factor=records.SETTLING_FLOOR_FACTOR), **SOLVER)
    units = {k: records.UNITS["max_abs_strain_deviation"] for k in extra.get(
        "decomposed_vs_full", ())}
    payload = records.write_json(
        a.json, experiment=name, command=records.command_line(f"experiments.{name}", argv),
        config=config_out, rows=rows, units=units, figures=figs, total_wall_time=total, **extra)
    if a.json:
        print("json:", a.json)
    return payload


if __name__ == "__main__":
    main()
