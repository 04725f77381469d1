"""The stiff solver against Dopri5 on the stiff PD loop, side by side in one process.

    python -m benchmarks.bench_stiff                  # 6 pieces, 160 s (PD settles at 152 s)
    python -m benchmarks.bench_stiff --quick          # 2 pieces, 20 s
    python -m benchmarks.bench_stiff --kp 50 --kd 50 --period 0.01 --t1 1   # high-gain PD
    python -m benchmarks.bench_stiff --hold torque --period 0.01 --t1 4     # torque held

The 6-piece PD row of Table 1 (experiment 1's arm and set point, Kp = 5, Kd = 0.5
unless --kp, --kd say otherwise; --controller robust: the robust regulator instead),
the law re-formed at the state, output every --period s; with --hold torque the
torque written at each output is held until the next) from the straight rod, over
--t1 s, with ``soro_spt.stiff_solver()`` and with ``diffrax.Dopri5()`` at rtol 1e-6 /
atol 1e-8, and a reference run with Dopri5 at rtol 1e-10 / atol 1e-12. Reports per
solver: compile time, run time (min of --repeat interleaved rounds; the reference
runs once), integrator steps (in all, and the most in one period), and the largest
difference of the final state (q, qd) from the reference run. A benchmark, not a test.
"""

from __future__ import annotations

import time

from experiments import cli, records, runtime

LOOSE, TIGHT = dict(rtol=1e-6, atol=1e-8), dict(rtol=1e-10, atol=1e-12)


def _parse(argv):
    ap = cli.parser("benchmarks.bench_stiff", __doc__, quick="2 pieces, 20 s (about a minute)")
    ap.add_argument("--pieces", type=cli.positive_int, default=None, help="default 6 (--quick 2)")
    ap.add_argument("--t1", type=cli.positive, default=None, help="horizon, s (default 160; --quick 20)")
    ap.add_argument("--period", type=cli.positive, default=0.25,
                    help="output period of the continuous law, s (default %(default)s)")
    ap.add_argument("--kp", type=cli.positive, default=None,
                    help="PD's Kp (default: experiment 1's, 5)")
    ap.add_argument("--kd", type=cli.positive, default=None,
                    help="PD's Kd (default: experiment 1's, 0.5)")
    ap.add_argument("--controller", choices=("pd", "robust"), default="pd",
                    help="pd (default) or the robust regulator (soro_spt.control.registry: "
                         "its gains shaped on the arm; --kp, --kd are PD's)")
    ap.add_argument("--hold", choices=("acceleration", "torque"), default="acceleration",
                    help="acceleration (default): the law re-formed at the state between "
                         "outputs; torque: the torque written at each output held until the next")
    ap.add_argument("--repeat", type=cli.positive_int, default=2, help="runs of each program")
    a = ap.parse_args(argv)
    if a.controller != "pd" and (a.kp is not None or a.kd is not None):
        ap.error("--kp and --kd are PD's gains; --controller robust shapes its own")
    a.pieces = a.pieces or (2 if a.quick else 6)
    a.t1 = a.t1 or (20.0 if a.quick else 160.0)
    return a


def _main(argv=None):
    a = _parse(argv)
    cli.check_writable(json_path=a.json)
    jax = runtime.start_jax(a)
    import diffrax
    import equinox as eqx
    import numpy as np

    import soro_spt
    from experiments import paper

    config = dict(paper.EXPERIMENT_1, pieces=a.pieces, fast=a.pieces - 1)
    config.update({k: v for k, v in (("kp", a.kp), ("kd", a.kd)) if v is not None})
    arm, partition, ref = paper.setup(config)
    ctrl = paper.controller(a.controller, config, partition)
    runs = {"stiff": (soro_spt.stiff_solver(), LOOSE), "dopri5": (diffrax.Dopri5(), LOOSE),
            "dopri5 tight": (diffrax.Dopri5(), TIGHT)}
    compiled, compile_s = {}, {}
    for name, (solver, tol) in runs.items():
        def go(arm, solver=solver, tol=tol):
            return soro_spt.simulate(arm, ctrl, ref, t1=a.t1, h_fast=a.period, slow_every=1,
                                     solver=solver, hold=a.hold, max_steps=1_000_000, throw=False,
                                     **tol)

        t0 = time.perf_counter()
        compiled[name] = eqx.filter_jit(go).lower(arm).compile()
        compile_s[name] = time.perf_counter() - t0
        print(f"compiling {name} ... ({compile_s[name]:.3g} s)", flush=True)
    wall, sols = {name: [] for name in runs}, {}
    for i in range(a.repeat):  # interleaved rounds: the machine's load hits all alike
        for name in runs:
            if name == "dopri5 tight" and i > 0:
                continue
            t0 = time.perf_counter()
            sols[name] = jax.block_until_ready(compiled[name](arm))
            wall[name].append(time.perf_counter() - t0)
            print(f"round {i + 1}: {name} {wall[name][-1]:.3g} s", flush=True)
    rows, finals = [], {}
    for name, (solver, tol) in runs.items():
        sol = sols[name]
        finals[name] = np.concatenate([np.asarray(sol.q[-1]), np.asarray(sol.qd[-1])])
        rows.append(dict(solver=name, status=int(sol.status), compile_time=compile_s[name],
                         wall_time=min(wall[name]), steps=int(np.asarray(sol.num_steps).sum()),
                         max_steps_per_period=int(np.asarray(sol.num_steps).max()),
                         **tol))
    for r in rows:
        r["final_state_error"] = float(np.abs(finals[r["solver"]] - finals["dopri5 tight"]).max())
    base = next(r for r in rows if r["solver"] == "dopri5")["wall_time"]
    law = (f"PD (Kp = {config['kp']:g}, Kd = {config['kd']:g})" if a.controller == "pd"
           else "the robust regulator")
    print(f"\n{a.pieces} pieces, {law}, "
          f"{a.t1:g} s, output every {a.period:g} s, {a.hold} hold")
    print(f"{'solver':>13} {'run (s)':>8} {'steps':>8} {'max/period':>10} {'compile (s)':>11} "
          f"{'|y - tight|':>11} {'dopri5 / this':>13}")
    for r in rows:
        print(f"{r['solver']:>13} {r['wall_time']:8.3g} {r['steps']:8d} "
              f"{r['max_steps_per_period']:10d} {r['compile_time']:11.3g} "
              f"{r['final_state_error']:11.2e} {base / r['wall_time']:13.3g}")
    if a.json:
        records.write_json(a.json, experiment="bench_stiff",
                           command=records.command_line("benchmarks.bench_stiff", argv),
                           config=dict(pieces=a.pieces, t1=a.t1, period=a.period,
                                       controller=a.controller, hold=a.hold,
                                       kp=config["kp"], kd=config["kd"]),
                           rows=rows, units=dict(wall_time="s", compile_time="s",
                                                 final_state_error="max abs over (q, qd)"))


def main(argv=None):
    cli.main(_main, argv)


if __name__ == "__main__":
    main()
