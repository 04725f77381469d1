"""Cost of the PCS forward dynamics (issue 2), and the same for soromox when it is installed.

    python -m benchmarks.bench_dynamics [--quick] [--json PATH] [--points K]
                                        [--soromox-python PATH] [--sequential]

For N = 1, 2, 4, 6, 8, 10 pieces of the paper arm (``paper_arm(N)``: gravity,
buoyancy, drag, tip load; ``K`` Gauss points per piece, the Arm default unless
``--points``), it prints:

- ``compile``: seconds to trace, compile and run the first jitted call;
- ``call``: one jitted ``forward_dynamics`` call from Python (median of many):
  mostly dispatch;
- ``in-loop``: a jitted fixed-step RK4 rollout of 1 s at dt = 1e-3 from the
  straight rod, divided by its 4000 evaluations (median of repeats): the cost
  that matters for simulation;
- ``vmap``: ``jit(vmap(forward_dynamics))`` over 1024 random states: states per
  second and microseconds per state.

soromox (PyPI, tud-phi) is timed on the same rollout with its spatial PCS model
(same N, same number of Gauss points; its model has no drag, buoyancy or tip
load), in its own interpreter when it is not importable here (``--soromox-python``,
default ``/tmp/soromox-venv/bin/python`` if present; see docs/performance.md).
``--sequential`` sets ``NPROC=1`` before JAX starts (for this process and the
soromox runner): XLA:CPU's intra-op pool then has one thread and runs every
kernel on the calling thread, which for one small trajectory is faster than
handing kernels between threads (docs/performance.md). Timings on a shared
machine are noisy: compare numbers from one run.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import subprocess
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import soro_spt as ss  # noqa: E402
from soro_spt.arm import DEFAULT_QUADRATURE_POINTS  # noqa: E402

PIECES = (1, 2, 4, 6, 8, 10)
DT = 1e-3
RUNNER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_soromox_runner.py")


def _median_time(fn, reps):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def rk4_rollout(arm, steps):
    """Jitted fixed-step RK4 of ``(q, qd)`` over ``steps`` steps of ``DT``."""

    def f(y):
        q, qd = y
        return qd, ss.forward_dynamics(arm, q, qd)

    def add(y, k, h):
        return jax.tree.map(lambda a, b: a + h * b, y, k)

    def step(y, _):
        k1 = f(y)
        k2 = f(add(y, k1, DT / 2))
        k3 = f(add(y, k2, DT / 2))
        k4 = f(add(y, k3, DT))
        return jax.tree.map(lambda a, b, c, d, e: a + DT / 6 * (b + 2 * c + 2 * d + e),
                            y, k1, k2, k3, k4), None

    return jax.jit(lambda y: jax.lax.scan(step, y, None, length=steps)[0])


def measure(n, points, quick):
    arm = ss.paper_arm(n, quadrature_points=points)
    q0 = ss.rest_strain(arm)
    qd0 = jnp.zeros_like(q0)
    fd = jax.jit(ss.forward_dynamics)

    t0 = time.perf_counter()
    jax.block_until_ready(fd(arm, q0, qd0))
    compile_s = time.perf_counter() - t0
    call_us = _median_time(lambda: fd(arm, q0, qd0), 50 if quick else 300) * 1e6

    steps = 200 if quick else int(round(1.0 / DT))
    roll = rk4_rollout(arm, steps)
    jax.block_until_ready(roll((q0, qd0)))
    loop_s = _median_time(lambda: roll((q0, qd0)), 3 if quick else 7)
    final = roll((q0, qd0))[0]
    finite = bool(jnp.all(jnp.isfinite(final)))

    batch = 128 if quick else 1024
    rng = np.random.default_rng(0)
    qs = q0 + 0.3 * jnp.asarray(rng.normal(size=(batch, arm.dof)))
    qds = jnp.asarray(rng.normal(size=(batch, arm.dof)))
    fv = jax.jit(jax.vmap(lambda q, qd: ss.forward_dynamics(arm, q, qd)))
    jax.block_until_ready(fv(qs, qds))
    vmap_s = _median_time(lambda: fv(qs, qds), 3 if quick else 7)
    return {"N": n, "points": points, "compile_s": compile_s, "call_us": call_us,
            "in_loop_us": loop_s / (4 * steps) * 1e6, "rollout_finite": finite,
            "vmap_batch": batch, "vmap_states_per_s": batch / vmap_s,
            "vmap_us_per_state": vmap_s / batch * 1e6}


def soromox_results(pieces, points, quick, python):
    """soromox's in-loop cost, or ``None`` (with the reason printed) when unavailable."""
    if importlib.util.find_spec("soromox") is not None:
        python = sys.executable
    elif python is None or not os.path.exists(python):
        print("soromox: skipped (not importable here; pass --soromox-python, "
              "see docs/performance.md)")
        return None
    cmd = [python, RUNNER, *map(str, pieces), "--points", str(points)] + (["--quick"] if quick else [])
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=3600)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
        print(f"soromox: skipped (runner failed: {err})")
        return None
    info = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"soromox {info['version']} (jax {info['jax']}) via {python}")
    return {r["N"]: r for r in info["results"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 1, 6 only, short rollouts, batch 128")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--points", type=int, default=DEFAULT_QUADRATURE_POINTS,
                    help="Gauss points per piece (default: the Arm default)")
    default_py = "/tmp/soromox-venv/bin/python"
    ap.add_argument("--soromox-python", default=default_py if os.path.exists(default_py) else None,
                    help="interpreter that has soromox installed")
    ap.add_argument("--sequential", action="store_true",
                    help="NPROC=1: XLA:CPU runs kernels on the calling thread (both libraries)")
    a = ap.parse_args(argv)
    if a.sequential:
        from jax._src import xla_bridge
        if xla_bridge.backends_are_initialized():
            raise RuntimeError("--sequential must take effect before JAX's CPU backend starts")
        os.environ["NPROC"] = "1"  # read by XLA when it sizes the CPU thread pool
    pieces = (1, 6) if a.quick else PIECES
    note = (f"{datetime.date.today()} | {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores | jax {jax.__version__} ({jax.devices()[0].platform}) | "
            f"x64 | K = {a.points} Gauss points per piece | NPROC={os.environ.get('NPROC', 'unset')}")
    print(note)
    ours = [measure(n, a.points, a.quick) for n in pieces]
    peer = soromox_results(pieces, a.points, a.quick, a.soromox_python)
    head = (f"{'N':>3} {'compile s':>9} {'call us':>8} {'in-loop us':>10} "
            f"{'vmap us/state':>13} {'vmap states/s':>13}")
    if peer:
        head += f" {'soromox in-loop us':>18} {'ratio':>6}"
    print(head)
    for r in ours:
        line = (f"{r['N']:>3} {r['compile_s']:>9.2f} {r['call_us']:>8.1f} {r['in_loop_us']:>10.2f} "
                f"{r['vmap_us_per_state']:>13.2f} {r['vmap_states_per_s']:>13.0f}")
        if peer and r["N"] in peer:
            p = peer[r["N"]]["in_loop_us"]
            r["soromox_in_loop_us"] = p
            line += f" {p:>18.1f} {p / r['in_loop_us']:>6.1f}"
        if not r["rollout_finite"]:
            line += "  (rollout not finite)"
        print(line)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"note": note, "soro_spt": ours, "soromox": peer}, fh, indent=1)


if __name__ == "__main__":
    main()
