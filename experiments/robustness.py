r"""Robustness maps: every controller with a wrong model of the arm, torque held.

    python -m experiments.robustness --quick
    python -m experiments.robustness --controllers spt pd --json out/robustness/robustness.json

The plant is experiment 1's arm (``paper_arm(6)``, 4 fast / 2 slow pieces, its set
point and gains; experiments/paper.py) on the full plant. Each member gives the
controller a model of the arm, ``paper_arm(6, young=110e3 (1 + d), ...)``, with one
parameter off by the relative error ``d`` (Young's modulus ``young``, ``viscosity``,
``density``, tip load ``tip_force`` = (0, 10 (1 + d), 0) N; -20 % .. +20 %) and the
others exact, and the 16 corners of the box (Young's modulus and viscosity +-20 %,
density and tip load +-10 %). The torque written at each fast sample is held until
the next (``hold="torque"``, what a digital controller on a robot does) at the
default rates, ``h_f`` = 0.01 s and ``h_s`` = 10 ``h_f``; 20 s simulated.

Each parameter is one batched sweep (soro_spt.sweep: every member's model is a
vmapped leaf; the batches are soro_spt.analysis.error_sweeps, each member
soro_spt.analysis.model_error_run), one compilation per controller, finished chunks written to
--out/sweeps/<controller>/<parameter> and reused by a re-run with the same settings.
The digital loop: --noise Q_STD,QD_STD (--noise-seed; the same noise for every member),
--delay S (whole fast periods) and --u-max U (torque saturation), recorded in the config.

Rows (--json): controller, parameter ("young", "viscosity", "density", "tip_force" or
"corner"), errors (the relative errors of the member's model), status (0 ok, else the
simulator's failure code), final_error, settling_time (2 % band, at least 2 s inside
before the end; null if never), peak_torque (max |u| over the run), failure_time,
steps. Figures: --out/robustness.png (final error and settling time against each
parameter's error, one curve per controller; failures as crosses at the top) and
--out/corners.png (soro_spt.plotting.robustness_maps). Docs: docs/robustness.md.
"""

from __future__ import annotations

import argparse
import os
import time

from experiments import cli, digital, paper, records, runtime

CONFIG = paper.EXPERIMENT_1
PARAMETERS = ("young", "viscosity", "density", "tip_force")
LABELS = {"young": "Young's modulus", "viscosity": "viscosity", "density": "density",
          "tip_force": "tip load"}
#: Half-widths of the corner box (relative errors).
CORNERS = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)
SPAN = 0.2
FULL = dict(values=17, t1=20.0, corners=True)
QUICK = dict(values=3, t1=4.0, corners=False)
QUICK_COST = ("3 values per parameter (-20, 0, +20 %%), no corners, 4 s simulated instead "
              "of 20 s: 9 members per controller, each controller compiling its batched "
              "loop once; a re-run with the same --out loads the finished chunks")
#: The members' outputs (kept in the sweeps' chunks).
OUTPUTS = ("settling_time", "final_error", "peak_torque", "status", "failure_time", "steps",
           "max_steps_per_period")


def controller_for(name: str, config: dict, partition, model, **gains):
    """The registry's controller ``name`` with ``gains``; a law that designs its gains on
    a model (``designs_on_model``) designs them on the controller's (wrong) model."""
    from soro_spt.control import registry

    extra = dict(model=model) if registry.entry(name).designs_on_model else {}
    return paper.controller(name, config, partition, **extra, **gains)


def member_function(name: str, config: dict, plant, partition, reference, **settings):
    """``{parameter: relative error} -> numbers`` of one torque-held run
    (soro_spt.analysis.model_error_run; pure JAX, never raises)."""
    from soro_spt.analysis import model_error_run

    def run(p):
        out = model_error_run(plant, reference, config["pieces"], p,
                              lambda m: controller_for(name, config, partition, m),
                              hold="torque", **settings)
        return {k: out[k] for k in OUTPUTS}

    return run


# ---------------------------------------------------------------- command line

def _parse(argv):
    ap = cli.parser("experiments.robustness", __doc__, quick=QUICK_COST)
    names = list(cli.CONTROLLER_NAMES)
    ap.add_argument("--controllers", nargs="+", choices=names, default=None, metavar="NAME",
                    help=f"controllers (default all: {' '.join(names)})")
    ap.add_argument("--values", type=cli.positive_int, default=None,
                    help="relative errors per parameter, -20 %% .. +20 %% (default 17; "
                         "--quick 3)")
    ap.add_argument("--corners", action=argparse.BooleanOptionalAction, default=None,
                    help="the 16 corners of the box (default: yes; --quick: no)")
    ap.add_argument("--t1", type=cli.positive, default=None, metavar="S",
                    help="horizon, s (default 20; --quick 4)")
    ap.add_argument("--max-steps", type=cli.positive_int, default=1024,
                    help="integrator steps per fast period; a period that needs more "
                         "counts as a failure (default %(default)s: steps under 1e-5 s "
                         "where a regulated run takes 1-30 per period)")
    ap.add_argument("--chunk-size", type=cli.positive_int, default=None,
                    help="members per chunk (default: the fewest padded members)")
    ap.add_argument("--layout", choices=("auto", "vmap", "map"), default="auto",
                    help="batch layout of soro_spt.sweep (default auto: map on CPUs)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    digital.add_digital(ap)
    a = ap.parse_args(argv)
    base = QUICK if a.quick else FULL
    a.controllers = list(dict.fromkeys(a.controllers or names))
    a.values = base["values"] if a.values is None else a.values
    a.t1 = base["t1"] if a.t1 is None else a.t1
    a.corners = base["corners"] if a.corners is None else a.corners
    cli.check_schedule(a.t1, CONFIG["h_fast"], CONFIG["slow_every"])
    digital.check_digital(a, h_fast=CONFIG["h_fast"], t1=a.t1)
    return a


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _parse(argv)
    cli.check_writable(json_path=a.json, folders=(a.out,))
    jax = runtime.start_jax(a, host_devices=os.cpu_count())

    from soro_spt.analysis import error_sweeps, model_arm, summarise_members
    from soro_spt.control import registry
    from soro_spt.sweep import batch_size, shared_chunk_size, sweep, tree_digest

    cfg = CONFIG
    plant, partition, reference = paper.setup(cfg)
    sets = error_sweeps(a.values, CORNERS, span=SPAN, corners=a.corners)
    devices = len(jax.devices())
    chunk = a.chunk_size or shared_chunk_size([batch_size(s) for s in sets.values()], devices)
    settings = dict(arm="paper", pieces=cfg["pieces"], fast=cfg["fast"], kp=cfg["kp"],
                    kd=cfg["kd"], strain=list(cfg["strain"]), t1=a.t1, h_fast=cfg["h_fast"],
                    slow_every=cfg["slow_every"], hold="torque", plant="full",
                    max_steps=a.max_steps, band=records.SETTLING_BAND,
                    min_dwell=records.SETTLING_MIN_DWELL,
                    nominal=dict(young=110e3, viscosity=3e3, density=2000.0, tip_force=10.0),
                    span=SPAN, corners=CORNERS)
    digital_rec, digital_kw = digital.digital_config(a), digital.digital_kwargs(a)
    # The sweeps' metadata names the digital loop only where there is one: the chunks of
    # an ideal loop written before these options existed stay reusable.
    loop = dict(digital=digital_rec) if digital_kw else {}
    rows, timings = [], {}
    t_all = time.perf_counter()
    for name in a.controllers:
        exact = model_arm(cfg["pieces"], dict.fromkeys(PARAMETERS, 0.0))
        nominal_ctrl = controller_for(name, cfg, partition, exact)
        fn = member_function(name, cfg, plant, partition, reference, t1=a.t1,
                             h_fast=cfg["h_fast"], slow_every=cfg["slow_every"],
                             max_steps=a.max_steps, floor=digital.settling_floor(a),
                             **digital_kw)
        meta = dict(settings, **loop, controller=name,
                    controller_type=type(nominal_ctrl).__name__,
                    controller_digest=tree_digest(nominal_ctrl),
                    designed_on_model=registry.entry(name).designs_on_model)
        t0 = time.perf_counter()
        print(f"{name}: {sum(batch_size(s) for s in sets.values())} members in "
              f"{len(sets)} sweeps (the first chunk compiles the batched loop)", flush=True)
        info = {}
        for pname, params in sets.items():
            res = sweep(fn, params, out_dir=os.path.join(a.out, "sweeps", name, pname),
                        chunk_size=chunk, metadata=dict(meta, parameter=pname),
                        progress=not a.no_progress, layout=a.layout)
            info[pname] = {k: res.info[k] for k in ("wall_time", "computed_members",
                                                    "loaded_members", "layout", "chunk_size")}
            for i in range(batch_size(params)):
                errors = {p: float(params[p][i]) for p in PARAMETERS}
                exact = not any(errors.values())
                label = pname if pname in PARAMETERS else "corner"
                for label in (PARAMETERS if exact else (label,)):
                    rows.append(dict(
                        controller=name, parameter=label, errors=errors,
                        status=int(res["status"][i]), final_error=res["final_error"][i],
                        settling_time=res["settling_time"][i],
                        peak_torque=res["peak_torque"][i], failure_time=res["failure_time"][i],
                        steps=int(res["steps"][i]),
                        max_steps_per_period=int(res["max_steps_per_period"][i])))
        timings[name] = dict(wall_time=time.perf_counter() - t0, sweeps=info)
        print(f"{name}: {cli.fmt(timings[name]['wall_time'])} s", flush=True)
    wall = time.perf_counter() - t_all
    rows = records.clean(rows)
    summary = summarise_members(rows, PARAMETERS)
    print(cli.table(summary, [("controller", "ctrl"), ("parameter", "parameter"),
                              ("members", "members"), ("failed", "failed"),
                              ("settled", "settled"), ("final_lo", "final error at -"),
                              ("final_0", "at 0"), ("final_hi", "at +"),
                              ("worst", "worst (ok runs)"), ("peak", "peak |u|")]))
    print(f"'-': failed run (or never settled); -/+: the most negative / positive error of the "
          f"parameter (corners: all -, all +). {devices} devices, wall time {cli.fmt(wall)} s")
    figs = []
    if not a.no_figures:
        from soro_spt import plotting

        figs = plotting.robustness_maps(rows, a.out, settings, parameters=PARAMETERS,
                                        labels=LABELS, box=CORNERS)
        print("figures:", ", ".join(figs))
    records.write_json(
        a.json, experiment="robustness",
        command=records.command_line("experiments.robustness", argv),
        config=dict(settings, **digital_rec, controllers=a.controllers, values=a.values,
                    corners_included=a.corners, chunk_size=chunk, layout=a.layout),
        units={"errors": "1 (relative error of the controller's model)",
               "failure_time": "s (simulated; start of the failing period)",
               "steps": "integrator steps over the run"},
        rows=rows, summary=summary, devices=[str(d) for d in jax.devices()], wall_time=wall,
        timings=timings, figures=figs)
    if a.json:
        print("json:", a.json)
    return rows


if __name__ == "__main__":
    main()
