"""Cost of the gradient of the closed-loop cost J with respect to the gains.

    python -m benchmarks.bench_gradient                 # SPT, 6 pieces, 10 s, 3 gains
    python -m benchmarks.bench_gradient --quick         # 3 pieces, 2 s
    python -m benchmarks.bench_gradient --controller pd # PD's 2 gains (stiff: slow)
    python -m benchmarks.bench_gradient --mode forward  # the gradient by forward mode

Compiles (AOT, timed apart) and runs two programs on the same closed loop: the
forward cost J(gains) (one simulation and the cost integral, ``differentiation=None``
as a run that is only simulated) and its value and
gradient with respect to the log gains, as ``soro_spt.tune`` computes it: reverse
mode through the simulation (diffrax's checkpointed adjoint inside each period, one
stored state per slow period) or, with --mode forward, forward mode (``jax.jacfwd``,
one tangent per gain). Reports the run times (median of --repeat
interleaved runs), the ratio gradient / forward and both compile times; in forward
mode also the floor of that ratio: one plant evaluation (``forward_dynamics``) against
its jvp with one tangent per gain, in a jitted loop, and the same for
``inverse_dynamics`` (no solve). Set point,
arm, gains and rates of experiment 1 (experiments.paper.EXPERIMENT_1); cost
weights soro_spt.tune.DEFAULT_COST_WEIGHTS. A benchmark, not a test.
"""

from __future__ import annotations

import statistics
import sys
import time

from experiments import cli, runtime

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
        jax = runtime.start_jax(a)
    import equinox as eqx
    import jax.numpy as jnp

    import soro_spt
    from experiments import paper, records
    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS, log_value_and_grad

    config = dict(paper.EXPERIMENT_1, pieces=a.pieces, fast=a.fast, t1=a.t1)
    arm, partition, ref = paper.setup(config)
    names = GAINS[a.controller]
    g0 = {"kp": config["kp"], "kd": config["kd"], "tau": 1.0}

    def cost(gains, arm, ref, differentiation=a.mode):
        ctrl = paper.controller(a.controller, config, partition, **gains)
        sol = soro_spt.simulate(arm, ctrl, ref, t1=a.t1, h_fast=config["h_fast"],
                                slow_every=config["slow_every"], rtol=a.rtol, atol=a.atol,
                                max_steps=a.max_steps, throw=False,
                                differentiation=differentiation)
        return measures.cost(sol, ref, **DEFAULT_COST_WEIGHTS)

    theta = {k: jnp.log(jnp.asarray(g0[k], float)) for k in names}
    # the forward run as a user simulates it (not differentiated: no step cap, no estimate)
    forward = lambda th, arm, ref: cost({k: jnp.exp(v) for k, v in th.items()}, arm, ref, None)  # noqa: E731
    gradient = lambda th, arm, ref: log_value_and_grad(lambda g: cost(g, arm, ref), a.mode)(th)  # noqa: E731
    programs, compile_times = {}, {}
    for name, fn in (("forward", forward), ("gradient", gradient)):
        label = name if name == "forward" else f"gradient, {a.mode} mode"
        with runtime.compiling(f"{label} ({a.controller}, {a.pieces} pieces, {a.t1:g} s)"):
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
    floor = _plant_floor(jax, jnp, soro_spt, arm, len(names), a.repeat) if a.mode == "forward" else None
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
    if floor:
        print(f"plant evaluation in a loop: {cli.fmt(floor['primal_us'])} us, its jvp with "
              f"{len(names)} tangents {cli.fmt(floor['jvp_us'])} us: {cli.fmt(floor['ratio'])}x "
              f"(the ratio's floor where the plant's evaluations dominate); inverse dynamics "
              f"(no solve) {cli.fmt(floor['inverse_primal_us'])} us, its jvp "
              f"{cli.fmt(floor['inverse_jvp_us'])} us: {cli.fmt(floor['inverse_ratio'])}x")
    cmd = records.command_line("benchmarks.bench_gradient", argv)
    return records.write_json(
        a.json, experiment="bench_gradient", command=cmd, rows=rows,
        config=dict(controller=a.controller, pieces=a.pieces, fast=a.fast, t1=a.t1,
                    gains={k: g0[k] for k in names}, max_steps=a.max_steps, rtol=a.rtol,
                    atol=a.atol, repeat=a.repeat, cost_weights=DEFAULT_COST_WEIGHTS, mode=a.mode,
                    h_fast=config["h_fast"], slow_every=config["slow_every"]),
        ratio=ratio, plant_floor=floor, cost=out["forward"], gradient={k: v for k, v in grad.items()},
        run_times=times)


def _plant_floor(jax, jnp, soro_spt, arm, tangents, repeat, n=2000):
    """Median time of one ``forward_dynamics`` evaluation and of its jvp with ``tangents``
    tangents (vmapped, as ``jax.jacfwd`` does), each in a jitted ``fori_loop`` of ``n``;
    the same for ``inverse_dynamics`` (the per-piece terms and the recursion's sums, no
    solve: what a hand-written tangent ``M^{-1} (u' - dID)`` would differentiate)."""
    import numpy as np

    rng = np.random.default_rng(0)
    q = soro_spt.rest_strain(arm) + 0.3 * jnp.asarray(rng.normal(size=arm.dof))
    qd, u = (jnp.asarray(rng.normal(size=arm.dof)) for _ in range(2))
    t = jnp.asarray(rng.normal(size=(2, tangents, arm.dof)))
    functions = {"": lambda q, qd: soro_spt.forward_dynamics(arm, q, qd, u),
                 "inverse_": lambda q, qd: soro_spt.inverse_dynamics(arm, q, qd, u)}

    def primal(f, c):  # a tiny explicit step keeps every evaluation dependent on the last
        return jax.lax.fori_loop(0, n, lambda i, c: (c[0] + 1e-9 * c[1], c[1] + 1e-9 * f(*c)), c)

    def tangent(f, c):
        def body(i, c):
            (q, qd), (tq, tqd) = c
            a, ta = jax.vmap(lambda dq, dqd: jax.jvp(f, (q, qd), (dq, dqd)), out_axes=(None, 0))(tq, tqd)
            return (q + 1e-9 * qd, qd + 1e-9 * a), (tq + 1e-9 * tqd, tqd + 1e-9 * ta)
        return jax.lax.fori_loop(0, n, body, c)

    out = {}
    for prefix, f in functions.items():
        for name, loop, x in (("primal_us", primal, (q, qd)),
                              ("jvp_us", tangent, ((q, qd), (t[0], t[1])))):
            prog = jax.jit(lambda x, loop=loop, f=f: loop(f, x)).lower(x).compile()
            jax.block_until_ready(prog(x))
            ts = []
            for _ in range(max(repeat, 3)):
                t0 = time.perf_counter()
                jax.block_until_ready(prog(x))
                ts.append(time.perf_counter() - t0)
            out[prefix + name] = 1e6 * statistics.median(ts) / n
        out[prefix + "ratio"] = out[prefix + "jvp_us"] / out[prefix + "primal_us"]
    return out


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
