"""Wall time to steady state for each Table 1 row, SPT and PD, against the paper's A100.

    python -m benchmarks.bench_regulation              # the three rows, PD extrapolated
    python -m benchmarks.bench_regulation --quick      # the 6-piece row
    python -m benchmarks.bench_regulation --full       # PD simulated until it settles
    python -m benchmarks.bench_regulation --repeat 3   # median of 3 compiled runs

Per run: compile time (ahead of time, separate), the compiled run's wall time over
the horizon (median of --repeat runs), the wall time to steady state (that times
the fraction of dynamics evaluations before the settling time; PD: extrapolated
from the linearised loop unless --full, see experiments.compare_pd), integrator
steps, and the ratio to the paper's time (experiments/paper.py). Targets: the
6-piece SPT run >= 500x faster than the paper's 18.01 min (<= ~2.2 s), the whole
table in under a minute including compilation. A benchmark, not a test. Rows
(--json): docs/results.md.
"""

from __future__ import annotations

import os
import time

from experiments import cli, paper, records, runtime

QUICK_COST = ("the 6-piece row only, with experiments.compare_pd's --quick settings (SPT over "
              "10 s, PD over 2 s then extrapolated): a few minutes the first time on a busy "
              "2-core CPU (two compilations), less with the compilation cache")
COLUMNS = [("pieces", "pieces"), ("controller", "ctrl"), ("compile_time", "compile (s)"),
           ("run_time", "run (s)"), ("horizon", "simulated (s)"),
           ("integrator_steps", "steps"), ("wall_time", "to steady state (s)"),
           ("wall_time_kind", "kind"), ("paper_time", "paper (s)"), ("ratio", "paper / this")]


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    ap = cli.parser("benchmarks.bench_regulation", __doc__, quick=QUICK_COST)
    ap.add_argument("--full", action="store_true", help="simulate PD until it settles (slow)")
    ap.add_argument("--repeat", type=cli.positive_int, default=1,
                    help="compiled runs per row, the median is kept (default %(default)s)")
    a = ap.parse_args(argv)
    cli.check_writable(json_path=a.json)
    jax = runtime.start_jax(a)
    from experiments import compare_pd

    configs = paper.TABLE_1[:1] if a.quick else paper.TABLE_1
    spt_cfg = compare_pd.QUICK_SPT if a.quick else compare_pd.SPT
    pd_cfg = compare_pd.QUICK_PD if a.quick else compare_pd.PD
    rows = []
    t_all = time.perf_counter()
    runs = [(c, name) for c in configs for name in ("spt", "pd")]
    for i, ((pieces, fast, slow), name) in enumerate(runs):
        if name == "spt":
            rec, _ = compare_pd.run_spt(pieces, fast, spt_cfg, repeat=a.repeat)
        else:
            rec, _ = compare_pd.run_pd(pieces, pd_cfg, full=a.full, repeat=a.repeat)
        times = paper.PAPER_TABLE_1_TIMES[(pieces, fast, slow)]
        paper_time = times[0 if name == "spt" else 1]
        wall = rec.get("wall_time")
        rec.update(pieces=pieces, fast=fast, slow=slow, controller=name,
                   paper_time=paper_time, ratio=paper_time / wall if wall else None)
        rows.append(rec)
        # One line per run (the runs print their compiling lines): the progress.
        print(f"[{i + 1}/{len(runs)}] {pieces} pieces {name.upper()}: to steady state "
              f"{cli.fmt(wall)} s ({rec.get('wall_time_kind') or '-'}), "
              f"{cli.fmt(time.perf_counter() - t_all)} s so far", flush=True)
    total = time.perf_counter() - t_all
    print(cli.table(rows, COLUMNS))
    print(f"\nwhole table incl. compilation: {cli.fmt(total)} s (target < 60 s)")
    spt6 = next(r for r in rows if r["pieces"] == 6 and r["controller"] == "spt")
    if spt6["wall_time"]:
        print(f"6-piece SPT to steady state: {cli.fmt(spt6['wall_time'])} s = "
              f"{cli.fmt(spt6['ratio'])}x faster than the paper's 18.01 min (target >= 500x)")
    command = records.command_line("benchmarks.bench_regulation", argv)
    print(f"machine: {jax.devices()[0].platform}, {os.cpu_count()} CPUs; command: {command}")
    payload = records.write_json(
        a.json, experiment="bench_regulation", command=command,
        config=dict(configs=[list(c) for c in configs], spt=spt_cfg, pd=pd_cfg, full=a.full,
                    repeat=a.repeat, kp=paper.EXPERIMENT_1["kp"], kd=paper.EXPERIMENT_1["kd"],
                    strain=list(paper.EXPERIMENT_1["strain"])),
        rows=rows, units={"paper_time": "s (wall clock, the paper's A100)",
                          "ratio": "1 (paper_time / wall_time)"},
        total_wall_time=total, devices=[str(d) for d in jax.devices()], cpus=os.cpu_count())
    if a.json:
        print("json:", a.json)
    return payload


if __name__ == "__main__":
    main()
