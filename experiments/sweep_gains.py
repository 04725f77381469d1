"""Batch gain sweeps (Kp x Kd grids) of the closed loop, with heatmaps.

    python -m experiments.sweep_gains --quick
    python -m experiments.sweep_gains --controller spt --kp 1 100 8 --kd 0.1 10 8 --chunk-size 16
    python -m experiments.sweep_gains --kp 1 100 32 --kd 0.1 10 32  # 1024 members
    # several processes (any launcher; one line per process):
    python -m experiments.sweep_gains --quick --coordinator 127.0.0.1:12355 --num-processes 2 --process-id 0

The XLA small-loop flag is on by default here (the runs are long against their
compilation: docs/sweeps.md, "Throughput"); --no-fast-loops turns it off.

Every CPU core is a host device (the members are sharded over them), unless
XLA_FLAGS already sets a device count; on a GPU machine the GPUs are used. Each
member is one closed-loop run on the paper's arm (experiment 1's set point,
partition and horizon by default, experiments/paper.py) with its own Kp and Kd.
Finished chunks are written to --out/sweep_<controller> and a re-run resumes from
them. Rows (--json): controller, kp, kd, status, settling_time (2 % band, >= 2 s
dwell), final_error, cost, peak_torque, steps. Figure: --out/sweep_heatmaps.png.
See docs/sweeps.md and docs/results.md.
"""

from __future__ import annotations

import os
import time

from experiments import cli, paper, records, runtime

CONFIG = paper.EXPERIMENT_1
#: What --quick costs (2-core CPU shared with other work).
QUICK_COST = ("SPT only, 3 x 3 grid, 8 s horizon (mostly compiling the batched closed "
              "loop); finished chunks in --out are reused. --controller both adds the PD "
              "sweep, a stiff continuous loop: ~5 integrator steps per period")


def _parse(argv=None):
    ap = cli.parser("experiments.sweep_gains", __doc__, quick=QUICK_COST, fast_loops=True)
    names = list(cli.CONTROLLER_NAMES)
    ap.add_argument("--controller", nargs="+", choices=names + ["both"], default=None,
                    help="controllers to sweep (both = spt pd; default both, --quick spt)")
    ap.add_argument("--pieces", type=cli.positive_int, default=CONFIG["pieces"],
                    help="pieces (default %(default)s)")
    ap.add_argument("--fast", type=cli.positive_int, default=CONFIG["fast"],
                    help="proximal fast pieces of the SPT partition, 1..pieces-1 "
                         "(default %(default)s)")
    ap.add_argument("--kp", type=float, nargs=3, metavar=("LO", "HI", "N"), default=None,
                    help="log-spaced Kp axis (default 1 100 6; --quick 2 20 3)")
    ap.add_argument("--kd", type=float, nargs=3, metavar=("LO", "HI", "N"), default=None,
                    help="log-spaced Kd axis (default 0.1 10 6; --quick 0.2 2 3)")
    ap.add_argument("--strain", type=cli.finite, nargs=6, default=None,
                    metavar=("KX", "KY", "KZ", "EX", "EY", "EZ"),
                    help="set point on every piece (default experiment 1's)")
    ap.add_argument("--t1", type=cli.positive, default=None, metavar="S",
                    help="horizon, s (default 10; --quick 8)")
    ap.add_argument("--h-fast", type=cli.positive, default=CONFIG["h_fast"], metavar="S",
                    help="fast period / PD recording period, s (default %(default)s)")
    ap.add_argument("--slow-every", type=cli.positive_int, default=CONFIG["slow_every"],
                    metavar="M", help="slow period in fast periods (default %(default)s)")
    ap.add_argument("--rtol", type=cli.positive, default=1e-6)
    ap.add_argument("--atol", type=cli.positive, default=1e-8)
    ap.add_argument("--max-steps", type=cli.positive_int, default=512,
                    help="integrator step budget per period (default %(default)s; a member that "
                         "exhausts it fails with status 1: SPT takes 1 step per period and PD "
                         "under 70 where they converge, so a larger budget is mostly spent on "
                         "diverging members; docs/sweeps.md)")
    ap.add_argument("--band", type=cli.fraction, default=None,
                    help="settling band, fraction of the initial error (default: the "
                         "experiments' rule, soro_spt.analysis.SETTLING_BAND, 0.02)")
    ap.add_argument("--chunk-size", type=cli.positive_int, default=None,
                    help="members per chunk (default 4 per device)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="jax.distributed coordinator (several processes)")
    ap.add_argument("--num-processes", type=cli.positive_int, default=None)
    ap.add_argument("--process-id", type=cli.nonnegative_int, default=None)
    a = ap.parse_args(argv)
    if a.kp is None:
        a.kp = [2.0, 20.0, 3] if a.quick else [1.0, 100.0, 6]
    if a.kd is None:
        a.kd = [0.2, 2.0, 3] if a.quick else [0.1, 10.0, 6]
    if a.t1 is None:
        a.t1 = 8.0 if a.quick else CONFIG["t1"]
    for name in ("kp", "kd"):
        lo, hi, n = getattr(a, name)
        if not (lo > 0 and hi >= lo and n >= 1 and n == int(n) and hi < float("inf")):
            ap.error(f"--{name} needs 0 < LO <= HI and an integer N >= 1, got {lo} {hi} {n}")
    a.controllers = []
    for name in a.controller or (["spt"] if a.quick else ["both"]):
        for c in (["spt", "pd"] if name == "both" else [name]):
            if c not in a.controllers:
                a.controllers.append(c)
    a.strain = tuple(a.strain) if a.strain is not None else CONFIG["strain"]
    cli.check_fast(a.pieces, a.fast)
    cli.check_schedule(a.t1, a.h_fast, a.slow_every)
    if a.coordinator and (a.num_processes is None or a.process_id is None):
        ap.error("--coordinator needs --num-processes and --process-id")
    if a.process_id is not None and a.num_processes is not None \
            and a.process_id >= a.num_processes:
        ap.error(f"--process-id must be < --num-processes = {a.num_processes}, "
                 f"got {a.process_id}")
    return a


def member_function(controller: str, arm, partition, reference, a):
    """``{"kp", "kd"} -> metrics`` of one closed-loop run (pure JAX, never raises).

    ``a``: ``t1``, ``h_fast``, ``slow_every``, ``rtol``, ``atol``, ``max_steps``,
    ``band`` (and optionally ``min_dwell``); the controller comes from
    ``paper.controller`` with the member's gains.
    """
    import jax.numpy as jnp

    import soro_spt
    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS

    min_dwell = getattr(a, "min_dwell", records.SETTLING_MIN_DWELL)
    config = {"pieces": arm.num_pieces, "kp": 1.0, "kd": 1.0}

    def run(m):
        c = paper.controller(controller, config, partition, kp=m["kp"], kd=m["kd"])
        two_rate = getattr(c, "partition", None) is not None
        sol = soro_spt.simulate(arm, c, reference, t1=a.t1, h_fast=a.h_fast,
                                slow_every=a.slow_every if two_rate else 1, rtol=a.rtol,
                                atol=a.atol, max_steps=a.max_steps, throw=False)
        out = records.metrics(sol, reference, a.band, min_dwell)
        out.update(cost=measures.cost(sol, reference, **DEFAULT_COST_WEIGHTS),
                   steps=jnp.sum(sol.num_steps), status=sol.status)
        return out

    return run


#: Heatmap axis labels: the SPT fast-layer gains are dimensionless (Kd^-1 Kp sets the
#: fast decay rate); the PD gains act on generalised forces.
GAIN_LABELS = {"spt": ("Kd (1)", "Kp (1)"),
               "pd": ("Kd (generalised force s per strain)", "Kp (generalised force per strain)")}


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _parse(argv)
    cli.check_writable(json_path=a.json, folders=(a.out,))
    jax = runtime.start_jax(a, host_devices=os.cpu_count())  # every core a device
    a.band = records.SETTLING_BAND if a.band is None else a.band  # (imports the library)
    if a.coordinator:
        jax.distributed.initialize(coordinator_address=a.coordinator,
                                   num_processes=a.num_processes, process_id=a.process_id)
    import numpy as np

    from soro_spt.sweep import grid, sweep
    from soro_spt.tune import DEFAULT_COST_WEIGHTS

    cfg = dict(CONFIG, pieces=a.pieces, fast=a.fast, strain=a.strain)
    arm, partition, reference = paper.setup(cfg)
    kp = np.geomspace(a.kp[0], a.kp[1], int(a.kp[2]))
    kd = np.geomspace(a.kd[0], a.kd[1], int(a.kd[2]))
    params = grid(kp=kp, kd=kd)
    for name in a.controllers:  # bad gains fail here, before anything compiles
        paper.controller(name, cfg, partition, kp=kp[0], kd=kd[0])
        paper.controller(name, cfg, partition, kp=kp[-1], kd=kd[-1])
    lead = jax.process_index() == 0
    results, rows, timings = {}, [], {}
    settings = {"arm": "paper", "pieces": a.pieces, "fast": a.fast, "strain": list(a.strain),
                "t1": a.t1, "h_fast": a.h_fast, "slow_every": a.slow_every, "rtol": a.rtol,
                "atol": a.atol, "max_steps": a.max_steps, "band": a.band,
                "min_dwell": records.SETTLING_MIN_DWELL, "cost": DEFAULT_COST_WEIGHTS,
                "outputs": "settling_time final_error peak_torque cost steps status"}
    t_all = time.perf_counter()
    for name in a.controllers:
        fn = member_function(name, arm, partition, reference, a)
        t0 = time.perf_counter()
        if lead:
            print(f"{name.upper()}: {len(params['kp'])} members (compiling one batched closed "
                  f"loop, then one bar step per chunk)", flush=True)
        res = sweep(fn, params, out_dir=os.path.join(a.out, f"sweep_{name}"),
                    chunk_size=a.chunk_size, metadata=dict(settings, controller=name),
                    progress=not a.no_progress)
        timings[name] = {"wall_time": time.perf_counter() - t0, **res.info}
        results[name] = res
        for i in range(len(params["kp"])):
            rows.append({"controller": name, "kp": params["kp"][i], "kd": params["kd"][i],
                         "status": int(res["status"][i]),
                         **{k: res[k][i] for k in ("settling_time", "final_error", "cost",
                                                   "peak_torque")},
                         "steps": int(res["steps"][i])})
    wall = time.perf_counter() - t_all
    if not lead:
        return rows
    rows = records.clean(rows)
    print(cli.table(rows, [("controller", "ctrl"), ("kp", "Kp"), ("kd", "Kd"),
                           ("status", "status"), ("settling_time", "settling (s)"),
                           ("final_error", "final error"), ("cost", "cost J"),
                           ("peak_torque", "peak |u|"), ("steps", "steps")]))
    print("settling '-': not inside the band for the last 2 s of the horizon (or failed: "
          "status != 0)")
    figs = []
    if not a.no_figures:
        from soro_spt import plotting

        figs.append(plotting.gain_heatmaps(
            results, kp, kd, os.path.join(a.out, "sweep_heatmaps.png"),
            gain_labels={n: GAIN_LABELS.get(n, ("Kd", "Kp")) for n in results},
            caption=f"never: not settled within the {a.t1:g} s horizon ({a.band:.0%} band, "
                    f"{records.SETTLING_MIN_DWELL:g} s dwell); failed: the integrator stopped "
                    f"(status != 0)"))
        print("figure:", figs[0])
    print(f"devices: {len(jax.devices())} ({jax.devices()[0].platform}), processes: "
          f"{jax.process_count()}, wall time {cli.fmt(wall)} s")
    records.write_json(a.json, experiment="sweep_gains",
                       command=records.command_line("experiments.sweep_gains", argv),
                       config=dict(settings, controllers=a.controllers, fast_loops=a.fast_loops,
                                   kp_axis=kp, kd_axis=kd,
                                   chunk_size=a.chunk_size),
                       rows=rows, devices=[str(d) for d in jax.devices()],
                       processes=jax.process_count(), wall_time=wall, timings=timings,
                       figures=figs)
    if a.json:
        print("json:", a.json)
    return rows


if __name__ == "__main__":
    main()
