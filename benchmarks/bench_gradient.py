"""Cost of the gradient of the closed-loop cost J with respect to the gains.

    python -m benchmarks.bench_gradient                 # SPT, 6 pieces, 10 s, 3 gains
    python -m benchmarks.bench_gradient --quick         # 3 pieces, 2 s
    python -m benchmarks.bench_gradient --controller pd # PD's 2 gains (stiff: slow)
    python -m benchmarks.bench_gradient --mode forward  # the gradient by forward mode

Compiles (AOT, timed apart) and runs two programs on the same closed loop: the
forward cost J(gains) (one simulation and the cost integral) and its value and
gradient with respect to the log gains, as ``soro_spt.tune`` computes it: reverse
mode through the simulation (diffrax's checkpointed adjoint inside each period, one
stored state per slow period) or, with --mode forward, forward mode (``jax.jacfwd``,
one tangent per gain). Reports the run times (median of --repeat
interleaved runs), the ratio gradient / forward and both compile times. Set point,
arm, gains and rates of experiment 1 (experiments.paper.EXPERIMENT_1); cost
weights soro_spt.tune.DEFAULT_COST_WEIGHTS. A benchmark, not a test.
"""

from __future__ import annotations

import statistics
import sys
import time

from experiments import cli

GAINS = {"spt": ("kp", "kd", "tau"), "pd": ("kp", "kd")}


def _parse(argv):
    ap = cli.parser("benchmarks.bench_gradient", __doc__,
                    quick="3 pieces (2 fast), 2 s horizon (compiles in about a minute)")
    ap.add_argument("--controller", choices=sorted(GAINS), default="spt")
    ap.add_argument("--pieces", type=cli.positive_int, default=None, help="default 6 (--quick 3)")
    ap.add_argument("--fast", type=cli.positive_int, default=None,
                    help="fast pieces (SPT), default 4 (--quick 2)")
    ap.add_argument("--t1", type=cli.positive, default=None, help="horizon, s (default 10; --quick 2)")
    ap.add_argument("--max-steps", type=cli.positive_int, default=16,
                    help="integrator steps per fast period (also the reverse-mode checkpointing)")
    ap.add_argument("--rtol", type=cli.positive, default=1e-6)
    ap.add_argument("--atol", type=cli.positive, default=1e-8)
    ap.add_argument("--repeat", type=cli.positive_int, default=3, help="runs of each program")
    ap.add_argument("--mode", choices=["reverse", "forward"], default="reverse",
                    help="reverse mode (jax.value_and_grad) or forward mode (jax.jacfwd, one "
                         "tangent per gain; the closed loop simulated with "
                         "differentiation='forward')")
    a = ap.parse_args(argv)
    a.pieces = a.pieces or (3 if a.quick else 6)
    a.fast = a.fast or (2 if a.quick else 4)
    a.t1 = a.t1 or (2.0 if a.quick else 10.0)
    if a.fast >= a.pieces:
        raise cli.CliError(f"--fast must be < --pieces, got {a.fast} and {a.pieces}")
    return a


def _main(argv=None):
    a = _parse(argv)
    cli.check_writable(json_path=a.json)
    if "jax" in sys.modules:  # started by the caller (tests): float64 only
        import jax

        jax.config.update("jax_enable_x64", True)
    else:
        jax = cli.start_jax(a)
    import equinox as eqx
    import jax.numpy as jnp

    import soro_spt
    from experiments import controllers, paper, records
    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS, log_value_and_grad

    config = dict(paper.EXPERIMENT_1, pieces=a.pieces, fast=a.fast, t1=a.t1)
    arm, partition, ref = paper.setup(config)
    names = GAINS[a.controller]
    g0 = {"kp": config["kp"], "kd": config["kd"], "tau": 1.0}

    def cost(gains, arm, ref):
        ctrl = controllers.make(a.controller, config, partition, **gains)
        sol = soro_spt.simulate(arm, ctrl, ref, t1=a.t1, h_fast=config["h_fast"],
                                slow_every=config["slow_every"], rtol=a.rtol, atol=a.atol,
                                max_steps=a.max_steps, throw=False, differentiation=a.mode)
        return measures.cost(sol, ref, **DEFAULT_COST_WEIGHTS)

    theta = {k: jnp.log(jnp.asarray(g0[k], float)) for k in names}
    forward = lambda th, arm, ref: cost({k: jnp.exp(v) for k, v in th.items()}, arm, ref)  # noqa: E731
    gradient = lambda th, arm, ref: log_value_and_grad(lambda g: cost(g, arm, ref), a.mode)(th)  # noqa: E731
    programs, compile_times = {}, {}
    for name, fn in (("forward", forward), ("gradient", gradient)):
        label = name if name == "forward" else f"gradient, {a.mode} mode"
        with cli.compiling(f"{label} ({a.controller}, {a.pieces} pieces, {a.t1:g} s)"):
            t0 = time.perf_counter()
            programs[name] = eqx.filter_jit(fn).lower(theta, arm, ref).compile()
            compile_times[name] = time.perf_counter() - t0
    times = {"forward": [], "gradient": []}
    out = {}
    for _ in range(a.repeat):
        for name, prog in programs.items():
            t0 = time.perf_counter()
            out[name] = jax.block_until_ready(prog(theta, arm, ref))
            times[name].append(time.perf_counter() - t0)
    J, grad = out["gradient"]
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["gradient"] / med["forward"]
    rows = [dict(program=k, run_time=med[k], min_run_time=min(times[k]),
                 compile_time=compile_times[k]) for k in programs]
    print(cli.table(rows, [("program", "program"), ("run_time", "run (s, median)"),
                           ("min_run_time", "run (s, min)"), ("compile_time", "compile (s)")]))
    print(f"J = {cli.fmt(out['forward'])} (gradient program: {cli.fmt(J)}); dJ/dlog(gain): "
          + ", ".join(f"{k} {cli.fmt(v)}" for k, v in grad.items()))
    print(f"gradient ({a.mode} mode) / forward = {cli.fmt(ratio)} (target <= 5), {a.repeat} interleaved runs; "
          f"compile forward {cli.fmt(compile_times['forward'])} s, gradient "
          f"{cli.fmt(compile_times['gradient'])} s")
    cmd = records.command_line("benchmarks.bench_gradient", argv)
    return records.write_json(
        a.json, experiment="bench_gradient", command=cmd, rows=rows,
        config=dict(controller=a.controller, pieces=a.pieces, fast=a.fast, t1=a.t1,
                    gains={k: g0[k] for k in names}, max_steps=a.max_steps, rtol=a.rtol,
                    atol=a.atol, repeat=a.repeat, cost_weights=DEFAULT_COST_WEIGHTS, mode=a.mode,
                    h_fast=config["h_fast"], slow_every=config["slow_every"]),
        ratio=ratio, cost=out["forward"], gradient={k: v for k, v in grad.items()},
        run_times=times)


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
