"""Table 1 of the paper: time to steady state, two-rate SPT against single-layer PD.

Rows (pieces: total / fast / slow): 6 / 4 / 2, 8 / 5 / 3, 10 / 7 / 3 on the paper arm
(experiments.paper: 2 m, 10 N tip load, xi^d = [0, 0, 0, 1, 0.5, 0] on every piece,
from the straight rod at rest). Settling: the error max_i |q_i - q^d_i| stays inside
2 % of its initial value to the end of the run, for at least 2 s (SPT) or one period
of PD's slowest mode.

Default: the paper's settings. Both controllers with Kp = 5, Kd = 0.5 (experiment 1's
gains; the paper gives none for Table 1's PD). SPT: the composite backstepping law at
h_f = 0.01 s, h_s = 0.1 s with its targets held, 10 s, Dopri5 (the inverted plant is
a double integrator: one step per period). PD: the compensated law, continuous, over
--pd-horizon (10 s); it settles on a scale of minutes, so its settling time is
extrapolated from the loop linearised at the target (soro_spt.analysis.continuous_modes,
linear_settling) and its wall time from the measured cost per simulated second (both
marked "extrapolated").

--full: PD simulated until it settles (chunks of --pd-horizon, each continuing from
where the last ended: one compiled program), with the stiff solver by default.

--fair: also the fair Table 1 beside the paper's (experiments.fair_table: every
controller's gains tuned by soro_spt.tune with the same cost, rates, hold and actuator
bound, then simulated until it settles). It compiles a tuning gradient per controller
and arm size; use --pieces to pick arm sizes.

Wall time to steady state: the compiled run's wall time (compilation reported
apart) up to the settling time (within a run, by the share of integrator steps
before it). Prints the table, writes Markdown (--markdown, default next to --json,
else DIR/table.md), JSON (--json, experiments.records) and figures (DIR). Docs:
docs/table1.md.
"""


from __future__ import annotations

import os
import time

from experiments import cli, fair_table, paper, records, runtime, table1
from experiments.fair_table import FAIR_MAX_STEPS  # noqa: F401 (docs/table1.md names it here)
from experiments.table1 import CAP, CONFIGS, KD, KP, PAPER, PAPER_PRINTED, SOLVERS, STRAIN, TOLERANCES

#: The rows run by default (the whole table: --pieces 6 8 10).
DEFAULT_PIECES = (6,)
#: SPT: the paper's rates, 10 s. PD: continuous law, recorded every dt.
SPT = dict(t1=10.0, h_fast=paper.EXPERIMENT_1["h_fast"], slow_every=paper.EXPERIMENT_1["slow_every"])
PD = dict(t1=10.0, dt=0.25)
QUICK_SPT = SPT
QUICK_PD = dict(t1=2.0, dt=0.05)
COLUMNS = [("pieces", "pieces"), ("split", "fast/slow"), ("name", "controller"),
           ("solver", "solver"), ("settle", "settling (simulated)"), ("final_error", "final error"),
           ("wall", "wall to steady state"), ("compile_time", "compile (s)"),
           ("integrator_steps", "steps"), ("paper", "paper (A100)"), ("ratio", "paper / this")]


def run_spt(pieces, fast, cfg=SPT, repeat=1):
    """The SPT row with the paper's gains: ``(record, joined Solution)``."""
    config, arm, partition, ref = table1.setup(pieces, fast)
    ctrl = paper.controller("spt", config, partition)
    settings = dict(t1=cfg["t1"], h_fast=cfg["h_fast"], slow_every=cfg["slow_every"],
                    solver=table1.solver("dopri5"), max_steps=4096, **TOLERANCES)
    label = f"SPT, {pieces} pieces, {cfg['t1']:g} s"
    joined, parts, runs = table1.until_settled(label, arm, ctrl, ref, settings, 0.0,
                                               settle=False)
    runs.repeat_first(repeat - 1)  # more runs of the same program: keep the fastest
    rec = table1.record(joined, parts, runs, ref)
    rec.update(controller="spt", gains=dict(kp=KP, kd=KD, tau=1.0), solver="dopri5",
               config=dict(settings, solver="dopri5", hold="acceleration"))
    return rec, joined


def run_pd(pieces, cfg=PD, full=False, repeat=1, solver="dopri5", fast=None):
    """The PD row with the paper's gains: ``(record, joined Solution)``; one run of
    ``cfg["t1"]`` s, extrapolated, or (``full``) continued until it settles."""
    import numpy as np

    from soro_spt.analysis import continuous_modes, linear_settling, wall_per_simulated_second

    config, arm, partition, ref = table1.setup(pieces, fast or pieces - 1)
    ctrl = paper.controller("pd", config, partition)
    settings = dict(t1=cfg["t1"], h_fast=cfg["dt"], slow_every=1, solver=table1.solver(solver),
                    max_steps=100_000, **TOLERANCES)
    with runtime.compiling(f"PD loop linearised at the target ({pieces} pieces)"):
        modes = continuous_modes(arm, ctrl, ref)
    threshold = table1.band(arm, ref)
    mode = modes.slowest
    period = 2 * np.pi / mode["frequency"] if mode["frequency"] > 0 else None
    label = f"PD ({solver}), {pieces} pieces, {cfg['t1']:g} s"
    joined, parts, runs = table1.until_settled(label, arm, ctrl, ref, settings,
                                               table1.confirm(period), settle=full)
    runs.repeat_first(repeat - 1 if not full else 0)
    rec = table1.record(joined, parts, runs, ref)
    rec.update(controller="pd", gains=dict(kp=KP, kd=KD), solver=solver, slowest_mode=mode,
               config=dict(settings, solver=solver, hold="continuous"))
    if rec["settling_time"] is None and rec["status"] == 0:
        last, T = parts[-1], float(joined.ts[-1])
        y_T = np.concatenate([np.asarray(last.q[-1]), np.asarray(last.qd[-1])])
        est, _ = linear_settling(modes, y_T, T, threshold)
        per_second = wall_per_simulated_second(last, runs.walls[-1])
        rec["wall_per_simulated_second"] = per_second
        if est is not None:
            rec.update(settling_time_estimate=est, extrapolated=True,
                       wall_time=rec["run_time"] + per_second * (est - T),
                       wall_time_kind="extrapolated")
    return rec, joined


def paper_table(rows_cfg, a):
    rows, sols = [], {}
    for pieces, fast, slow in rows_cfg:
        for name, solver in [("spt", "dopri5")] + [("pd", s) for s in a.pd_solvers]:
            if name == "spt":
                rec, sol = run_spt(pieces, fast, SPT, repeat=a.repeat)
            else:
                rec, sol = run_pd(pieces, a.pd_cfg, full=a.full, solver=solver, fast=fast,
                                  repeat=a.repeat)
            rec.update(pieces=pieces, fast=fast, slow=slow,
                       paper_time=PAPER[(pieces, fast, slow)][0 if name == "spt" else 1])
            rows.append(rec)
            sols[(pieces, name if len(a.pd_solvers) == 1 or name == "spt"
                  else f"{name} ({solver})")] = sol
            print(f"  {pieces} pieces {name.upper()} ({solver}): settling "
                  f"{table1.settle_text(rec)}, wall to steady state {table1.wall_text(rec)}, "
                  f"{rec['integrator_steps']} steps over {cli.fmt(rec['horizon'])} s", flush=True)
    return rows, sols


def display(r):
    d = table1.display(r)
    d["paper"] = PAPER_PRINTED[(r["pieces"], r["fast"], r["slow"])][r["controller"] != "spt"]
    d["ratio"] = f"{cli.fmt(r['paper_time'] / r['wall_time'])}x" if r["wall_time"] else "-"
    return d


def caption(a):
    how = ("simulated until it settles" if a.full else
           f"simulated for {a.pd_cfg['t1']:g} s, its settling time extrapolated from the loop "
           "linearised at the target")
    return (f"Table 1 with the paper's settings: SPT and PD both with Kp = {KP:g}, Kd = {KD:g} "
            f"(experiment 1's gains; the paper does not give its PD gains). SPT: h_f = "
            f"{SPT['h_fast']:g} s, h_s = {SPT['h_fast'] * SPT['slow_every']:g} s, targets held, "
            f"Dopri5, {SPT['t1']:g} s. PD: the continuous law, {' and '.join(a.pd_solvers)} "
            f"solver, {how}. rtol 1e-6, atol 1e-8; wall time without compilation.")


# ---------------------------------------------------------------- command line

def _parse(argv):
    ap = cli.parser("experiments.compare_pd", __doc__,
                    quick="only the 6-piece row, PD over 2 s (CI)")
    ap.add_argument("--full", action="store_true",
                    help="simulate PD until it settles (minutes of simulated time)")
    ap.add_argument("--fair", action="store_true",
                    help="also the fair table: every controller tuned (experiments.fair_table)")
    ap.add_argument("--pieces", type=int, nargs="+", choices=[c[0] for c in CONFIGS],
                    default=None, help="the rows, by number of pieces (default: 6, the first "
                                       "row; 6 8 10 for the whole table)")
    ap.add_argument("--pd-horizon", type=cli.positive, default=None, metavar="S",
                    help="PD run length, s: the horizon before extrapolating, or each run "
                         "of --full (default 10; --quick 2)")
    ap.add_argument("--solver", choices=SOLVERS, nargs="+", default=None,
                    help="integrator of the loops that keep the plant's viscoelastic forces "
                         "(PD; in --fair also the robust regulator): dopri5 (explicit, "
                         "stability-limited steps) or stiff (soro_spt.stiff_solver()); both: "
                         "one PD row each, side by side. Default: stiff with --full and "
                         "--fair, dopri5 for the default short horizon (docs/performance.md, "
                         "'Stiff solver')")
    fair_table.add_arguments(ap)
    ap.add_argument("--repeat", type=cli.positive_int, default=1, metavar="N",
                    help="runs of each short program, fastest kept (default 1)")
    ap.add_argument("--markdown", default=None, metavar="PATH",
                    help="Markdown table (default: next to --json, else DIR/table.md)")
    a = ap.parse_args(argv)
    a.pd_cfg = dict(QUICK_PD if a.quick else PD)
    if a.pd_horizon is not None:
        a.pd_cfg["t1"] = a.pd_horizon
    r = a.pd_cfg["t1"] / a.pd_cfg["dt"]
    if abs(r - round(r)) > 1e-9 * r:
        raise cli.CliError(f"--pd-horizon must be a whole number of PD periods "
                           f"({a.pd_cfg['dt']:g} s), got {a.pd_cfg['t1']:g}")
    default = "stiff" if a.full or a.fair else "dopri5"
    a.pd_solvers = list(dict.fromkeys(a.solver or [default]))
    a.fair_solver = a.pd_solvers[-1] if a.solver else "stiff"
    a.markdown = a.markdown or (os.path.splitext(a.json)[0] + ".md" if a.json else
                                os.path.join(a.out, "table.md"))
    return a


def _main(argv=None):
    a = _parse(argv)
    folders = [os.path.dirname(os.path.abspath(a.markdown))]
    if not a.no_figures:
        folders.append(a.out)
    cli.check_writable(json_path=a.json, folders=folders)
    jax = runtime.start_jax(a)

    rows_cfg = [c for c in CONFIGS if c[0] in (a.pieces or DEFAULT_PIECES)]
    command = records.command_line("experiments.compare_pd", argv)
    t_all = time.perf_counter()
    cap = caption(a)
    print(cap, flush=True)
    rows, sols = paper_table(rows_cfg, a)
    md = table1.markdown([display(r) for r in rows], COLUMNS, cap, command)
    print()
    print(cli.table([display(r) for r in rows], COLUMNS))
    fair_rows, fair_sols, fcap = [], {}, None
    if a.fair:
        fair_rows, fair_sols, fcap, fair_md = fair_table.run(rows_cfg, rows, a, command)
        md += "\n" + fair_md
    total = time.perf_counter() - t_all
    print(f"\ntotal wall time (compilation included): {cli.fmt(total)} s on "
          f"{jax.devices()[0].platform} ({os.cpu_count()} CPUs)")
    figures = []
    if not a.no_figures:
        from soro_spt import plotting

        figures.append(plotting.wall_time_points(rows, os.path.join(a.out, "wall_times.png")))
        figures += table1.error_figures(rows_cfg, sols, a.out)
        if a.fair:
            figures += table1.error_figures(rows_cfg, fair_sols, a.out, suffix="_fair")
        print("figures:", ", ".join(figures))
    with open(a.markdown, "w") as f:
        f.write(md)
    config = dict(arm="paper", gains=dict(kp=KP, kd=KD), strain=STRAIN,
                  pieces=[c[0] for c in rows_cfg], spt=dict(SPT, solver="dopri5"),
                  pd=dict(a.pd_cfg, solvers=a.pd_solvers), full=a.full, cap=CAP,
                  settling=dict(band=records.SETTLING_BAND,
                                min_dwell=records.SETTLING_MIN_DWELL),
                  tolerances=TOLERANCES, fair=a.fair,
                  fair_settings=fair_table.settings(a, fair_rows) if a.fair else None)
    payload = records.write_json(
        a.json, experiment="compare_pd", command=command, config=config,
        rows=[dict(r, table="paper") for r in rows] + [dict(r, table="fair") for r in fair_rows],
        captions=dict(paper=cap, fair=fcap), total_wall_time=total, figures=figures,
        markdown=a.markdown, devices=[str(d) for d in jax.devices()], cpus=os.cpu_count())
    print(f"markdown: {a.markdown}" + (f" | json: {a.json}" if a.json else ""))
    return payload


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
