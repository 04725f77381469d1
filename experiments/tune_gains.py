"""Gradient-based tuning of the SPT gains (Adam on log gains, gradients through the closed loop).

    python -m experiments.tune_gains --quick
    python -m experiments.tune_gains --steps 40 --json out/tune_gains/tune.json
    python -m experiments.tune_gains --sweep-json out/sweep_gains/sweep.json

Starts from the paper's experiment-1 gains (fast Kp = 5, Kd = 0.5; slow law of
Thm 3, tau = 1 s) and minimises J = int e^T Q e + e_dot^T R e_dot + r u^T u dt
(soro_spt.tune.DEFAULT_COST_WEIGHTS) over the fast Kp, Kd and the slow time
scale tau. Rows (--json): the paper's gains, the tuned gains and, with
--sweep-json (from experiments.sweep_gains), the sweep's best SPT grid point, each
with cost, settling time (2 % band, >= 2 s dwell), final error and status; the
iterations separately. Figure: --out/tune_gains.png. The gradient is forward mode
(one tangent per tuned gain, --mode forward, the default: it compiles in well under
half the time of reverse mode, --mode reverse). See docs/tuning.md.
"""

from __future__ import annotations

import contextlib
import json
import os
import time

from experiments import cli, paper, records, runtime

CONFIG = paper.EXPERIMENT_1
#: The defaults: experiment 1 (6 pieces, 4 fast, 10 s, h_f = 0.01 s, h_s = 0.1 s), 30 steps.
DEFAULTS = dict(pieces=CONFIG["pieces"], fast=CONFIG["fast"], t1=CONFIG["t1"],
                h_fast=CONFIG["h_fast"], slow_every=CONFIG["slow_every"], steps=30)
#: --quick: a 3-piece arm (2 fast), 2 s horizon at h_f = 0.02 s, 3 Adam steps.
QUICK = dict(pieces=3, fast=2, t1=2.0, h_fast=0.02, slow_every=5, steps=3)
QUICK_COST = ("3 pieces (2 fast), 2 s horizon, h_f = 0.02 s, 3 Adam steps: its cost is "
              "compiling the forward-mode gradient, the one program of the run (--mode "
              "reverse compiles for longer)")
PAPER_GAINS = {"kp": CONFIG["kp"], "kd": CONFIG["kd"], "tau": 1.0}


def _parse(argv=None):
    ap = cli.parser("experiments.tune_gains", __doc__, quick=QUICK_COST)
    ap.add_argument("--pieces", type=cli.positive_int, default=None,
                    help="pieces (default 6; --quick 3)")
    ap.add_argument("--fast", type=cli.positive_int, default=None,
                    help="proximal fast pieces, 1..pieces-1 (default 4; --quick 2)")
    ap.add_argument("--t1", type=cli.positive, default=None, metavar="S",
                    help="horizon, s (default 10; --quick 2)")
    ap.add_argument("--steps", type=cli.positive_int, default=None,
                    help="Adam iterations (default 30; --quick 3)")
    ap.add_argument("--lr", type=cli.positive, default=0.1,
                    help="Adam step in log-gain space (default %(default)s)")
    ap.add_argument("--tune", nargs="+", default=["kp", "kd", "tau"],
                    choices=["kp", "kd", "tau"], help="which gains to tune")
    ap.add_argument("--strain", type=cli.finite, nargs=6, default=None,
                    metavar=("KX", "KY", "KZ", "EX", "EY", "EZ"),
                    help="set point on every piece (default experiment 1's)")
    ap.add_argument("--h-fast", type=cli.positive, default=None, metavar="S",
                    help="fast period, s (default 0.01; --quick 0.02)")
    ap.add_argument("--slow-every", type=cli.positive_int, default=None, metavar="M",
                    help="slow period in fast periods (default 10; --quick 5)")
    ap.add_argument("--rtol", type=cli.positive, default=1e-8)
    ap.add_argument("--atol", type=cli.positive, default=1e-10)
    ap.add_argument("--max-steps", type=cli.positive_int, default=16,
                    help="integrator steps per fast period (also the size of the "
                         "reverse-mode checkpointing: small keeps gradients cheap)")
    ap.add_argument("--mode", choices=["forward", "reverse"], default="forward",
                    help="how the gradient is computed: forward mode, one tangent per "
                         "tuned gain (default), or reverse mode")
    ap.add_argument("--no-check", action="store_true",
                    help="do not check the first iterate's gradient against central "
                         "differences (by default a relative mismatch above 1e-4 stops the "
                         "run with both numbers: soro_spt.tune(..., check=True))")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--sweep-json", default=None, metavar="PATH",
                    help="experiments.sweep_gains JSON to compare with its best SPT grid point")
    a = ap.parse_args(argv)
    base = QUICK if a.quick else DEFAULTS
    for key, value in base.items():
        if getattr(a, key) is None:
            setattr(a, key, value)
    a.strain = tuple(a.strain) if a.strain is not None else CONFIG["strain"]
    cli.check_fast(a.pieces, a.fast)
    cli.check_schedule(a.t1, a.h_fast, a.slow_every)
    a.best = best_grid_point(a.sweep_json) if a.sweep_json else None
    return a


def best_grid_point(path):
    """The SPT row of lowest cost in an ``experiments.sweep_gains`` JSON (``CliError``
    if it cannot be read)."""
    try:
        with open(path) as f:
            rows = json.load(f)["rows"]
    except OSError as err:
        raise cli.CliError(f"--sweep-json: cannot read {path!r}: {err.strerror or err}") from None
    except (ValueError, KeyError, TypeError):
        raise cli.CliError(f"--sweep-json: {path!r} is not an experiments.sweep_gains JSON "
                           f"(no 'rows')") from None
    spt = [r for r in rows if r.get("controller") == "spt" and r.get("cost") is not None]
    return min(spt, key=lambda r: r["cost"]) if spt else None


def closed_loop(a):
    """``gains -> Solution`` of experiment 1 under the multi-rate SPT law, and the
    reference. ``a``: ``pieces``, ``fast``, ``t1``, ``h_fast``, ``slow_every``, ``rtol``,
    ``atol``, ``max_steps`` (and optionally ``strain`` and ``mode``, the differentiation)."""
    import soro_spt

    cfg = dict(CONFIG, pieces=a.pieces, fast=a.fast,
               strain=getattr(a, "strain", CONFIG["strain"]))
    arm, partition, reference = paper.setup(cfg)

    def run(g):
        g = {**PAPER_GAINS, **g}
        c = soro_spt.SPTController(partition, soro_spt.FastBackstepping(g["kp"], g["kd"]),
                                   soro_spt.SlowBackstepping(tau=g["tau"]))
        return soro_spt.simulate(arm, c, reference, t1=a.t1, h_fast=a.h_fast,
                                 slow_every=a.slow_every, rtol=a.rtol, atol=a.atol,
                                 max_steps=a.max_steps, throw=False,
                                 differentiation=getattr(a, "mode", "reverse"))

    return run, reference


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _parse(argv)
    cli.check_writable(json_path=a.json, folders=() if a.no_figures else (a.out,))
    runtime.start_jax(a)
    import jax.numpy as jnp
    import numpy as np

    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS, tune

    run, reference = closed_loop(a)
    init = {k: PAPER_GAINS[k] for k in a.tune}

    def cost(g):  # J (inf for a failed run) and, as aux, what the table reports
        sol = run(g)
        J = measures.cost(sol, reference, **DEFAULT_COST_WEIGHTS)
        return jnp.where(sol.status == 0, J, jnp.inf), dict(
            records.metrics(sol, reference), cost=J, status=sol.status)

    t0 = time.perf_counter()
    first = contextlib.ExitStack()  # the compiling line, closed by the first iteration
    checked = "" if a.no_check else ", its gradient checked"
    first.enter_context(runtime.compiling(f"the cost gradient ({a.mode} mode through the closed "
                                      f"loop; the first iteration{checked})"))
    bars = []  # the bar starts after the compiling line has ended (no mixed lines)

    def log(i, J, g):
        if not bars:
            first.close()
            bars.append(runtime.progress(a.steps + 1, "tuning", unit="iter",
                                     disable=a.no_progress))
        bars[0].update(1)
        bars[0].set_postfix_str(f"J = {cli.fmt(J)}")

    try:
        res = tune(cost, init, steps=a.steps, learning_rate=a.lr, callback=log, mode=a.mode,
                   has_aux=True, check=not a.no_check)
    finally:
        first.close()
        for bar in bars:
            bar.close()
    final = {k: float(v) for k, v in res.final_gains.items()}
    wall = time.perf_counter() - t0

    def row(label, gains, i):
        # the measures of iterate i, from the program that computed its cost and gradient
        m = {k: float(v[i]) for k, v in res.aux.items()}
        return dict(gains=label, **{k: float(gains.get(k, PAPER_GAINS[k])) for k in PAPER_GAINS},
                    **{k: (v if np.isfinite(v) else None) for k, v in m.items()
                       if k != "status"}, status=int(m["status"]))

    rows = [row("paper", init, 0), row("tuned", final, res.best)]
    if a.best is not None:
        rows.append(dict(gains="best grid point (sweep, its own horizon and tolerances)",
                         kp=a.best["kp"], kd=a.best["kd"], tau=PAPER_GAINS["tau"],
                         cost=a.best["cost"], settling_time=a.best.get("settling_time"),
                         final_error=a.best.get("final_error"),
                         peak_torque=a.best.get("peak_torque"), status=a.best.get("status")))
    print()
    print(cli.table(rows, [("gains", "gains"), ("kp", "Kp"), ("kd", "Kd"), ("tau", "tau (s)"),
                           ("cost", "cost J"), ("settling_time", "settling (s)"),
                           ("final_error", "final error"), ("peak_torque", "peak |u|"),
                           ("status", "status")]))
    if rows[0]["settling_time"] is None or rows[1]["settling_time"] is None:
        print(f"settling '-': not inside the {records.SETTLING_BAND:.0%} band for the last "
              f"{cli.fmt(records.SETTLING_MIN_DWELL)} s of the {cli.fmt(a.t1)} s horizon "
              f"(the slow layer needs about 8 s)")
    print(f"wall time {cli.fmt(wall)} s (first iteration with compilation "
          f"{cli.fmt(res.compile_time)} s)")
    figs = []
    if not a.no_figures:
        from soro_spt import plotting

        figs.append(plotting.tuning_history(res, os.path.join(a.out, "tune_gains.png")))
        print("figure:", figs[0])
    iterations = [dict(iteration=i, cost=float(res.costs[i]),
                       **{k: float(v[i]) for k, v in res.gains.items()},
                       **{f"grad_{k}": float(v[i]) for k, v in res.grads.items()})
                  for i in range(len(res.costs))]
    config = dict(arm="paper", pieces=a.pieces, fast=a.fast, strain=list(a.strain), t1=a.t1,
                  h_fast=a.h_fast, slow_every=a.slow_every, rtol=a.rtol, atol=a.atol,
                  max_steps=a.max_steps, steps=a.steps, learning_rate=a.lr, tuned=a.tune,
                  mode=a.mode, gradient_checked=not a.no_check,
                  cost_weights=DEFAULT_COST_WEIGHTS, sweep_json=a.sweep_json,
                  settling=dict(band=records.SETTLING_BAND,
                                min_dwell=records.SETTLING_MIN_DWELL))
    payload = records.write_json(
        a.json, experiment="tune_gains",
        command=records.command_line("experiments.tune_gains", argv), config=config,
        rows=rows, units={"grad_kp": "cost per unit Kp (dJ/dKp)",
                          "grad_kd": "cost per unit Kd (dJ/dKd)",
                          "grad_tau": "cost per s (dJ/dtau)"},
        iterations=iterations, wall_time=wall, compile_time=res.compile_time, figures=figs)
    if a.json:
        print("json:", a.json)
    return payload


if __name__ == "__main__":
    main()
