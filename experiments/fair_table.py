"""The fair Table 1 (``python -m experiments.compare_pd --fair``): every controller of
soro_spt.control.registry has its gains tuned by soro_spt.tune (Adam on log gains, the
cost soro_spt.tune.DEFAULT_COST_WEIGHTS over 10 s, --fair-steps steps from
:func:`initial_gains`), all with the same rates (h_f = 0.01 s, h_s = 0.1 s), the same
hold (the law re-formed at the current state between samples) and the same actuator
bound (saturation |u_i| <= u_max in the simulation; u_max = the larger peak force of
the two paper-gain controllers on that arm), then simulated until it settles (no
extrapolation). The gradients are forward mode (--fair-mode forward, the default: one
tangent per gain; --fair-mode reverse for the other). docs/table1.md, "A fair Table 1".
"""

from __future__ import annotations

import time

from experiments import cli, paper, table1
from experiments.table1 import KD, KP, TOLERANCES

#: Horizon of the tuning cost, rates, Adam settings.
FAIR = dict(t1=table1.RUN_LENGTH, h_fast=0.01, slow_every=10)
FAIR_STEPS = 4
FAIR_LEARNING_RATE = 0.2
#: Integrator steps per fast period (also the size of the reverse-mode checkpointing):
#: SPT/CT need one; the stiff solver 7-30 on PD's paper gains and up to 67 in the first
#: 10 ms of high-gain PD (Kp = Kd = 50: the step transient), hence 256; Dopri5 on a
#: stiff loop hundreds.
FAIR_MAX_STEPS = {"spt": 16, "stiff": 256, "dopri5": 4096}
#: Initial gains per controller name (a registered controller that is not listed starts
#: from its registry entry's ``tuning_start``).
INITIAL_GAINS = {"spt": {"kp": KP, "kd": KD, "tau": 1.0}, "pd": {"kp": 50.0, "kd": 50.0}}
#: The controllers of the fair table (the registry's names).
FAIR_CONTROLLERS = cli.CONTROLLER_NAMES
COLUMNS = [("pieces", "pieces"), ("split", "fast/slow"), ("name", "controller"),
           ("gains", "tuned gains"), ("cost", "J"), ("settle", "settling (s)"),
           ("final_error", "final error"), ("peak_torque", "peak |u|"),
           ("wall", "wall to steady state"), ("integrator_steps", "steps"),
           ("solver", "solver"), ("extrapolated", "extrapolated")]


def add_arguments(ap):
    ap.add_argument("--fair-controllers", nargs="+", choices=FAIR_CONTROLLERS, default=None,
                    metavar="NAME", help="the controllers of the fair table (default: all, "
                                         f"{' '.join(FAIR_CONTROLLERS)})")
    ap.add_argument("--fair-steps", type=cli.positive_int, default=FAIR_STEPS, metavar="N",
                    help="Adam steps per controller and arm size (default %(default)s)")
    ap.add_argument("--fair-mode", choices=["forward", "reverse"], default="forward",
                    help="how the tuning gradients are computed: forward mode, one tangent "
                         "per gain (default), or reverse mode (soro_spt.tune's mode)")


def initial_gains(name):
    """Where tuning starts: INITIAL_GAINS here, else the registry entry's tuning start."""
    from soro_spt.control import registry

    return dict(INITIAL_GAINS.get(name) or registry.entry(name).tuning_start)


def settings(a, rows):
    """The fair table's settings for the JSON config."""
    return dict(FAIR, adam_steps=a.fair_steps, solver=a.fair_solver, gradient_mode=a.fair_mode,
                learning_rate=FAIR_LEARNING_RATE,
                initial_gains={n: initial_gains(n) for n in (r["controller"] for r in rows)})


def tune_one(name, config, arm, partition, ref, u_max, run_settings, solver, a):
    """``soro_spt.tune.tune`` of one controller's gains, printing each iterate;
    ``(TuneResult, wall time)``, ``None`` when the controller cannot be tuned."""
    import jax.numpy as jnp

    import soro_spt
    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS, tune

    g0 = initial_gains(name)

    def cost(g):
        ctrl = paper.controller(name, config, partition, **g)
        sol = soro_spt.simulate(arm, ctrl, ref, throw=False, u_max=jnp.asarray(u_max, float),
                                differentiation=a.fair_mode, **run_settings)
        return measures.cost(sol, ref, **DEFAULT_COST_WEIGHTS)

    t0 = time.perf_counter()
    print(f"tuning {name.upper()} ({config['pieces']} pieces, {solver}): "
          f"{a.fair_steps} Adam steps from " + ", ".join(f"{k} = {cli.fmt(v)}"
                                                        for k, v in g0.items()), flush=True)

    def log(i, J, g):
        first = (f" (compiling the gradient and the first step: "
                 f"{cli.fmt(time.perf_counter() - t0)} s)" if i == 0 else "")
        print(f"    iterate {i}: J = {cli.fmt(J)}, " + ", ".join(
            f"{k} = {cli.fmt(float(v))}" for k, v in g.items()) + first, flush=True)

    try:
        res = tune(cost, g0, steps=a.fair_steps, learning_rate=FAIR_LEARNING_RATE,
                   callback=log, mode=a.fair_mode, check=True)
    except (TypeError, ValueError, NotImplementedError) as err:
        print(f"    skipped {name}: {str(err).splitlines()[0]}", flush=True)
        return None
    return res, time.perf_counter() - t0


def table(rows_cfg, paper_rows, a):
    """Tune every controller (same cost, rates, hold and bound), then simulate it until
    it settles: ``(rows, {(pieces, name): joined Solution})``."""
    from soro_spt.control import registry

    names = a.fair_controllers or list(FAIR_CONTROLLERS)
    rows, sols = [], {}
    for pieces, fast, slow in rows_cfg:
        config, arm, partition, ref = table1.setup(pieces, fast)
        u_max = max(r["peak_torque"] for r in paper_rows if r["pieces"] == pieces
                    and r["peak_torque"] is not None)
        for name in names:
            # a law that keeps the plant's viscoelastic forces makes a stiff loop (the
            # --solver choice applies); the others invert the plant (Dopri5, one step)
            keeps = registry.entry(name).keeps_plant
            solver = a.fair_solver if keeps else "dopri5"
            run_settings = dict(FAIR, solver=table1.solver(solver), **TOLERANCES,
                                max_steps=FAIR_MAX_STEPS[solver if keeps else "spt"])
            tuned = tune_one(name, config, arm, partition, ref, u_max,
                             run_settings, solver, a)
            if tuned is None:
                continue
            res, tune_time = tuned
            gains = {k: float(v) for k, v in res.final_gains.items()}
            ctrl = paper.controller(name, config, partition, **gains)
            label = f"{name.upper()} (tuned, {solver}), {pieces} pieces, {FAIR['t1']:g} s"
            joined, parts, runs = table1.until_settled(label, arm, ctrl, ref, run_settings,
                                                       table1.confirm(None), u_max=u_max)
            rec = table1.record(joined, parts, runs, ref)
            rec.update(controller=name, pieces=pieces, fast=fast, slow=slow, tuned_gains=gains,
                       initial_gains=initial_gains(name), costs=[float(c) for c in res.costs],
                       cost=float(min(res.costs)), tuning_time=tune_time,
                       tuning_compile_time=res.compile_time, u_max=u_max, solver=solver,
                       config=dict(run_settings, solver=solver, hold="acceleration"))
            rows.append(rec)
            sols[(pieces, name)] = joined
            print(f"  {pieces} pieces {name.upper()} tuned: settling {table1.settle_text(rec)}, "
                  f"peak |u| {cli.fmt(rec['peak_torque'])} (bound {cli.fmt(u_max)}), tuning "
                  f"{cli.fmt(tune_time)} s", flush=True)
    return rows, sols


def caption(rows, steps):
    bounds = {r["pieces"]: r["u_max"] for r in rows}
    return (f"Fair Table 1: every controller's gains tuned by Adam on log gains ({steps} steps, "
            f"learning rate {FAIR_LEARNING_RATE:g}, the cost soro_spt.tune.DEFAULT_COST_WEIGHTS "
            f"over {FAIR['t1']:g} s), the same rates (h_f = {FAIR['h_fast']:g} s, h_s = "
            f"{FAIR['h_fast'] * FAIR['slow_every']:g} s), the same hold (each law re-formed at "
            "the current state between its samples) and the same force bound (saturation "
            "|u_i| <= u_max in the simulation, u_max = the larger peak |u| of the paper-gain "
            "SPT and PD runs: " + ", ".join(f"{cli.fmt(v)} at {p} pieces"
                                            for p, v in bounds.items()) +
            "); every row simulated until it settles (none extrapolated).")


def display(r):
    d = table1.display(r)
    d["gains"] = ", ".join(f"{k} {cli.fmt(v)}" for k, v in r["tuned_gains"].items())
    d["settle"] = cli.fmt(r["settling_time"]) if r["settling_time"] is not None else "never"
    d["extrapolated"] = "no" if not r["extrapolated"] else "yes"
    return d


def run(rows_cfg, paper_rows, a, command):
    """The fair table, printed: ``(rows, solutions, caption, Markdown)``."""
    print()
    rows, sols = table(rows_cfg, paper_rows, a)
    cap = caption(rows, a.fair_steps)
    print()
    print(cap)
    print(cli.table([display(r) for r in rows], COLUMNS))
    return rows, sols, cap, table1.markdown([display(r) for r in rows], COLUMNS, cap, command)
