"""First-call cost of closed-loop programs: tracing, lowering and XLA's compilation.

    python -m benchmarks.bench_compile                       # spt, pd, robust; 3 pieces, 1 s
    python -m benchmarks.bench_compile --cases robust --repeat 3
    python -m benchmarks.bench_compile --emitters legacy     # the test suite's XLA setting

Each case runs in a fresh Python process without the persistent compilation cache,
builds its controller and calls ``soro_spt.simulate`` once; the times are JAX's own
(``jax.monitoring``: ``jaxpr_trace_duration``, ``jaxpr_to_mlir_module_duration``,
``backend_compile_duration``, summed over every program the call compiles) and the
call's wall time. Cases: ``spt`` (the paper's law, acceleration hold), ``pd``
(compensated PD), ``robust`` (the robust regulator, torques held). Most of the test
suite's time is such first calls (docs/performance.md, "Test suite"). A benchmark,
not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from experiments import cli, runtime

CASES = ("spt", "pd", "robust")
EVENTS = {"trace": "/jax/core/compile/jaxpr_trace_duration",
          "lower": "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "compile": "/jax/core/compile/backend_compile_duration"}
#: XLA:CPU's element-wise fusion emitters, as tests/conftest.py sets them.
LEGACY_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
COLUMNS = [("case", "case"), ("trace", "trace (s)"), ("lower", "lower (s)"),
           ("compile", "XLA compile (s)"), ("first_call", "first call (s)"),
           ("programs", "programs")]


def main(argv=None):
    return cli.main(_main, argv)


def _parse(argv):
    ap = cli.parser("benchmarks.bench_compile", __doc__,
                    quick="the spt case only (about 15 s on the 2-core CPU)")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--pieces", type=cli.positive_int, default=3)
    ap.add_argument("--t1", type=cli.positive, default=1.0, help="horizon (s)")
    ap.add_argument("--repeat", type=cli.positive_int, default=1,
                    help="fresh processes per case (the median is reported)")
    ap.add_argument("--emitters", choices=["default", "legacy"], default="default",
                    help="XLA's fusion emitters: its default, or the element-wise ones the "
                         "test suite uses")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)  # one case, this process
    a = ap.parse_args(argv)
    if a.pieces < 2:
        raise cli.CliError(f"--pieces must be >= 2 (one fast and one slow piece), got {a.pieces}")
    if a.quick:
        a.cases = ["spt"]
    return a


def _main(argv=None):
    a = _parse(argv)
    if a.child:
        return _child(a)
    cli.check_writable(json_path=a.json)
    env = dict(os.environ)
    if a.emitters == "legacy" and "fusion_emitters" not in env.get("XLA_FLAGS", ""):
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + LEGACY_EMITTERS).strip()
    rows = []
    for case in a.cases:
        runs = []
        for i in range(a.repeat):
            print(f"{case}: fresh process {i + 1}/{a.repeat} ...", end="", flush=True)
            cmd = [sys.executable, "-m", "benchmarks.bench_compile", "--child", case,
                   "--pieces", str(a.pieces), "--t1", str(a.t1), "--no-cache"]
            done = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if done.returncode != 0:
                raise cli.CliError(f"case {case} failed: {done.stderr.strip().splitlines()[-1:]}")
            runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(f" ({runs[-1]['first_call']:.1f} s)", flush=True)
        rows.append(dict(case=case, **{k: statistics.median(r[k] for r in runs)
                                       for k in ("trace", "lower", "compile", "first_call")},
                         programs=runs[0]["programs"]))
    print(f"first calls, {a.pieces} pieces, {a.t1:g} s, XLA emitters: {a.emitters}; "
          f"median of {a.repeat} fresh process(es)")
    print(cli.table(rows, COLUMNS))
    if a.json:
        from experiments import records

        records.write_json(a.json, experiment="benchmarks.bench_compile",
                           command=records.command_line("benchmarks.bench_compile", argv),
                           config=dict(cases=a.cases, pieces=a.pieces, t1=a.t1,
                                       repeat=a.repeat, emitters=a.emitters),
                           rows=rows, units=dict(trace="s", lower="s", compile="s",
                                                 first_call="s"))
    return 0


def _child(a):
    import time

    jax = runtime.start_jax(a)
    import jax.monitoring as monitoring

    totals = {k: 0.0 for k in EVENTS}
    count = [0]

    def listen(event, duration, **_):
        for k, name in EVENTS.items():
            if event == name:
                totals[k] += duration
                count[0] += k == "compile"

    monitoring.register_event_duration_secs_listener(listen)
    import soro_spt as S

    n = a.pieces
    arm = S.paper_arm(n, quadrature_points=2)
    ref = S.SetPoint.uniform(n, [0, 0, 0, 1, 0.5, 0])
    part = S.Partition.proximal(n, n - 1)
    kw = dict(t1=a.t1, h_fast=0.01, slow_every=10, throw=False)
    t0 = time.perf_counter()
    if a.child == "spt":
        sol = S.simulate(arm, S.SPTController(part, S.FastBackstepping(5.0, 0.5)), ref, **kw)
    elif a.child == "pd":
        sol = S.simulate(arm, S.PDController(50.0, 50.0), ref, **kw)
    else:
        ctrl = S.RobustStrainRegulator.shaped(part, arm, ref.q)
        t0 = time.perf_counter()  # the shaping's own program is not the closed loop's
        for k in totals:
            totals[k] = 0.0
        count[0] = 0
        sol = S.simulate(arm, ctrl, ref, hold="torque", **kw)
    jax.block_until_ready(sol.q)
    first = time.perf_counter() - t0
    print(json.dumps(dict(totals, first_call=first, programs=count[0], ok=bool(sol.ok))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
