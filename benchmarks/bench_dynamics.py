"""Cost of the PCS forward dynamics, side by side with the assembled-mass-matrix form and soromox.

    python -m benchmarks.bench_dynamics [--quick] [--json PATH] [--pieces N ...] [--points K ...]
                                        [--modes MODE ...] [--fast-loops | --no-fast-loops]
                                        [--sequential] [--repeats R] [--soromox-python PATH]

For each thread/compiler configuration (``--modes``; each runs in its own
sub-process, because XLA reads its settings once, when JAX's CPU backend starts):

- ``default``: the environment as given;
- ``sequential``: ``NPROC=1``: XLA:CPU's intra-op pool has one thread and runs every
  kernel on the calling thread;
- ``fast-loops``: ``XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000``:
  XLA:CPU compiles a whole ``while``/``scan`` loop (here: the RK4 rollout with every
  evaluation inside it) into one kernel instead of launching each fused kernel on its
  own (it skips loops that contain a custom call such as LAPACK's Cholesky);
- ``sequential+fast-loops``: both.

and for the paper arm (``paper_arm(N)``: gravity, buoyancy, drag, tip load) with
``N`` pieces and ``K`` Gauss points per piece, it measures in one process:

- ``recursion``: :func:`soro_spt.forward_dynamics` (articulated-body recursion, O(N));
- ``matrix``: ``solve_mass(*mass_and_forces(arm, q, qd))`` (``M`` assembled, LAPACK Cholesky);
- ``computed torque``: one plant evaluation under a law ``u = M a - s`` (what SPT and the
  computed-torque baseline cost between samples): ``ID + FD`` (the inverse dynamics and
  the forward recursion from one set of per-piece terms, as in the closed loop) against
  ``M, Cholesky`` (``M a - s`` with ``M`` assembled, then the Cholesky solve);
- ``in-loop``: a jitted fixed-step RK4 rollout of 1 s at dt = 1e-3 from the straight
  rod, divided by its 4000 evaluations; both forms' rollouts timed in interleaved
  rounds: wall clock (min, and median in the JSON) and process CPU time (min; all
  threads, so it exceeds the wall clock when XLA's pool runs kernels in parallel, and it
  is the steadier figure on a loaded machine for the one-thread configurations): the
  cost that matters for simulation;
- ``compile``: seconds to trace, compile and run the rollout once;
- ``call``: one jitted ``forward_dynamics`` call from Python (median): mostly dispatch;
- ``vmap``: ``jit(vmap(forward_dynamics))`` over 1024 random states, microseconds per state;

then soromox (PyPI, tud-phi) on the same rollout with its spatial PCS model (same
N and K; its model has no drag, buoyancy or tip load) in the same configuration, in its
own interpreter (``--soromox-python``, default ``/tmp/soromox-venv/bin/python`` when
present; docs/performance.md). Without it the comparison is skipped. Timings on a shared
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

PIECES = (1, 2, 4, 6, 8, 10, 16)
DT = 1e-3
HERE = os.path.dirname(os.path.abspath(__file__))
RUNNER = os.path.join(HERE, "_soromox_runner.py")
FAST_LOOPS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
MODES = ("default", "sequential", "fast-loops", "sequential+fast-loops")


def mode_environment(mode, base=None):
    """The environment of a sub-process that runs ``mode`` (see the module docstring)."""
    env = dict(os.environ if base is None else base)
    parts = mode.split("+")
    if "sequential" in parts:
        env["NPROC"] = "1"  # read by XLA when it sizes the CPU thread pool
    if "fast-loops" in parts:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + FAST_LOOPS).strip()
    return env


# ---------------------------------------------------------------------------
# Worker: one configuration, both soro_spt forms (JAX is imported only here)
# ---------------------------------------------------------------------------


def _forward_dynamics_matrix(arm, q, qd):
    """The assembled-matrix form: ``qdd = M^{-1} s`` with ``(M, s)`` from ``mass_and_forces``
    and LAPACK's Cholesky (``solve_mass``), O(N^2) blocks + O(N^3) solve."""
    import soro_spt as ss
    from soro_spt.dynamics import solve_mass

    return solve_mass(*ss.mass_and_forces(arm, q, qd))


def _target(arm, q, qd):
    """A computed-torque target acceleration (a stiff PD toward the rest strain)."""
    import soro_spt as ss

    return -25.0 * (q - ss.rest_strain(arm)) - 10.0 * qd


def _computed_torque_recursion(arm, q, qd):
    """A computed-torque plant evaluation: the law ``u = M a - s`` by the inverse dynamics
    and the plant's response by the forward recursion, one set of per-piece terms (as
    ``ModelTerms`` does in the closed loop); no ``M``, no LAPACK."""
    from soro_spt.dynamics import piece_terms
    from soro_spt.forward_inverse import accelerations_of, forces_for

    pieces = piece_terms(arm, q, qd)
    return accelerations_of(pieces, forces_for(pieces, _target(arm, q, qd)))


def _computed_torque_matrix(arm, q, qd):
    """The same evaluation with ``(M, s)`` assembled: ``u = M a - s``, ``M^{-1} (s + u)`` by Cholesky."""
    import soro_spt as ss
    from soro_spt.dynamics import solve_mass

    M, s = ss.mass_and_forces(arm, q, qd)
    return solve_mass(M, M @ _target(arm, q, qd))


def rk4_rollout(arm, steps, fd):
    """Jitted fixed-step RK4 of ``(q, qd)`` over ``steps`` steps of ``DT`` with ``qdd = fd(arm, q, qd)``."""
    import jax

    def f(y):
        q, qd = y
        return qd, fd(arm, q, qd)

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


def _timed(fn, cpu=False):
    """Wall seconds of ``fn()`` (and the process CPU seconds, all threads, if ``cpu``), its output."""
    import jax

    t0, c0 = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(fn())
    wall = time.perf_counter() - t0
    return ((wall, time.process_time() - c0) if cpu else wall), out


def measure(n, points, quick, repeats):
    """One (N, K): compile, call, in-loop (both forms, interleaved), vmap."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import soro_spt as ss

    arm = ss.paper_arm(n, quadrature_points=points)
    q0 = ss.rest_strain(arm)
    qd0 = jnp.zeros_like(q0)
    fd = jax.jit(ss.forward_dynamics)
    call_compile_s, _ = _timed(lambda: fd(arm, q0, qd0))
    call_us = float(np.median([_timed(lambda: fd(arm, q0, qd0))[0] for _ in range(50 if quick else 300)])) * 1e6

    steps = 200 if quick else int(round(1.0 / DT))
    forms = {"recursion": ss.forward_dynamics, "matrix": _forward_dynamics_matrix,
             "ct_recursion": _computed_torque_recursion, "ct_matrix": _computed_torque_matrix}
    rolls, out = {}, {"N": n, "points": points, "call_compile_s": call_compile_s, "call_us": call_us}
    finals = {}
    for name, f in forms.items():
        rolls[name] = rk4_rollout(arm, steps, f)
        out[f"{name}_compile_s"], finals[name] = _timed(lambda: rolls[name]((q0, qd0)))
    times = {name: [] for name in forms}
    for _ in range(repeats):
        for name in forms:
            times[name].append(_timed(lambda: rolls[name]((q0, qd0)), cpu=True)[0])
    per = 1e6 / (4 * steps)
    for name in forms:
        wall, cpu = np.array(times[name]).T * per
        out[f"{name}_us"], out[f"{name}_median_us"] = float(np.min(wall)), float(np.median(wall))
        out[f"{name}_cpu_us"] = float(np.min(cpu))
    qa, qb = finals["recursion"][0], finals["matrix"][0]
    out["rollout_finite"] = bool(jnp.all(jnp.isfinite(qa)))
    out["rollouts_rel_diff"] = float(jnp.max(jnp.abs(qa - qb)) / jnp.max(jnp.abs(qb - q0)))
    qa, qb = finals["ct_recursion"][0], finals["ct_matrix"][0]
    out["ct_rel_diff"] = float(jnp.max(jnp.abs(qa - qb)) / jnp.max(jnp.abs(qb - q0)))

    batch = 128 if quick else 1024
    rng = np.random.default_rng(0)
    qs = q0 + 0.3 * jnp.asarray(rng.normal(size=(batch, arm.dof)))
    qds = jnp.asarray(rng.normal(size=(batch, arm.dof)))
    fv = jax.jit(jax.vmap(lambda q, qd: ss.forward_dynamics(arm, q, qd)))
    jax.block_until_ready(fv(qs, qds))
    vmap_s = float(np.median([_timed(lambda: fv(qs, qds))[0] for _ in range(3 if quick else 7)]))
    out["vmap_batch"], out["vmap_us_per_state"] = batch, vmap_s / batch * 1e6
    return out


def worker(pieces, points, quick, repeats):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxlib

    results = [measure(n, k, quick, repeats) for k in points for n in pieces]
    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "results": results}


# ---------------------------------------------------------------------------
# Orchestration: one sub-process per configuration, soromox after it
# ---------------------------------------------------------------------------


def _run_json(cmd, env):
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=7200, env=env, cwd=os.path.dirname(HERE))
    return json.loads(out.stdout.strip().splitlines()[-1])


def soromox_results(pieces, points, quick, repeats, python, env):
    """soromox's in-loop cost per (N, K), or ``None`` (with the reason printed)."""
    if python is None and importlib.util.find_spec("soromox") is not None:
        python = sys.executable
    if python is None or not os.path.exists(python):
        print("soromox: skipped (not importable here; pass --soromox-python, see docs/performance.md)")
        return None
    results = {}
    for k in points:
        cmd = [python, RUNNER, *map(str, pieces), "--points", str(k), "--repeats", str(repeats)]
        try:
            info = _run_json(cmd + (["--quick"] if quick else []), env)
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
            print(f"soromox: skipped (runner failed: {err})")
            return None
        results.update({(r["N"], k): r for r in info["results"]})
    results["version"], results["jax"] = info["version"], info["jax"]
    return results


def run_mode(mode, a):
    env = mode_environment(mode)
    cmd = [sys.executable, "-m", "benchmarks.bench_dynamics", "--worker", "--repeats", str(a.repeats),
           "--pieces", *map(str, a.pieces), "--points", *map(str, a.points)] + (["--quick"] if a.quick else [])
    ours = _run_json(cmd, env)
    peer = soromox_results(a.pieces, a.points, a.quick, a.repeats, a.soromox_python, env)
    rows = []
    for r in ours["results"]:
        p = None if peer is None else peer.get((r["N"], r["points"]))
        if p is not None:
            r["soromox_us"], r["soromox_median_us"] = p["in_loop_min_us"], p["in_loop_us"]
            r["soromox_cpu_us"], r["soromox_compile_s"] = p["in_loop_cpu_us"], p["compile_s"]
        rows.append(dict(r, mode=mode))
    versions = {"jax": ours["jax"], "jaxlib": ours["jaxlib"],
                "soromox": None if peer is None else peer["version"]}
    return rows, versions


def _print_table(rows):
    """Per configuration and (N, K): wall (min of the rounds) and CPU time per evaluation, ratios."""
    print(f"{'':>21} {'':>3} {'':>2} | {'recursion':^13} | {'matrix':^13} | {'soromox':^13} | "
          f"{'soromox/rec.':^11} | {'soromox/mat.':^11} | {'compile s':^14} |")
    print(f"{'mode':>21} {'N':>3} {'K':>2} | {'wall':>6} {'cpu':>6} | {'wall':>6} {'cpu':>6} | {'wall':>6} {'cpu':>6} | "
          f"{'wall':>5} {'cpu':>5} | {'wall':>5} {'cpu':>5} | {'rec':>4} {'mat':>4} {'sx':>4} | "
          f"{'call us':>7} {'vmap us':>7}")
    nan = float("nan")
    for r in rows:
        sx, sxc = r.get("soromox_us", nan), r.get("soromox_cpu_us", nan)
        line = (f"{r['mode']:>21} {r['N']:>3} {r['points']:>2} | {r['recursion_us']:>6.1f} {r['recursion_cpu_us']:>6.1f} | "
                f"{r['matrix_us']:>6.1f} {r['matrix_cpu_us']:>6.1f} | {sx:>6.1f} {sxc:>6.1f} | "
                f"{sx / r['recursion_us']:>5.1f} {sxc / r['recursion_cpu_us']:>5.1f} | "
                f"{sx / r['matrix_us']:>5.1f} {sxc / r['matrix_cpu_us']:>5.1f} | "
                f"{r['recursion_compile_s']:>4.0f} {r['matrix_compile_s']:>4.0f} {r.get('soromox_compile_s', nan):>4.0f} | "
                f"{r['call_us']:>7.1f} {r['vmap_us_per_state']:>7.2f}")
        if not r["rollout_finite"] or r["rollouts_rel_diff"] > 1e-8:
            line += f"  (rollout finite: {r['rollout_finite']}, rel. diff {r['rollouts_rel_diff']:.1e})"
        print(line)


def _print_computed_torque(rows):
    """Per configuration: one computed-torque plant evaluation (law and response)."""
    print("\ncomputed-torque plant evaluation (u = M a - s, then qdd), in the RK4 loop, us (wall):")
    print(f"{'mode':>21} {'N':>3} {'K':>2} {'ID + FD':>8} {'M, Cholesky':>11} {'ratio':>6} {'rel. diff':>9}")
    for r in rows:
        print(f"{r['mode']:>21} {r['N']:>3} {r['points']:>2} {r['ct_recursion_us']:>8.1f} "
              f"{r['ct_matrix_us']:>11.1f} {r['ct_matrix_us'] / r['ct_recursion_us']:>6.1f} "
              f"{r['ct_rel_diff']:>9.1e}")


def _print_best(rows):
    """Per (N, K): each library at its best configuration (wall clock)."""
    if len({r["mode"] for r in rows}) < 2 or not any("soromox_us" in r for r in rows):
        return
    print("\neach library at its best configuration (min wall time over the modes):")
    print(f"{'N':>3} {'K':>2} {'recursion us':>12} {'mode':>21} {'soromox us':>10} {'mode':>21} {'ratio':>6}")
    for key in sorted({(r["N"], r["points"]) for r in rows}):
        sel = [r for r in rows if (r["N"], r["points"]) == key and "soromox_us" in r]
        if not sel:
            continue
        ours = min(sel, key=lambda r: r["recursion_us"])
        peer = min(sel, key=lambda r: r["soromox_us"])
        print(f"{key[0]:>3} {key[1]:>2} {ours['recursion_us']:>12.2f} {ours['mode']:>21} "
              f"{peer['soromox_us']:>10.1f} {peer['mode']:>21} {peer['soromox_us'] / ours['recursion_us']:>6.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_dynamics", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="N = 1, 6 only, short rollouts, batch 128")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--pieces", type=int, nargs="+", default=None, help=f"numbers of pieces (default {PIECES})")
    ap.add_argument("--points", type=int, nargs="+", default=None,
                    help="Gauss points per piece (default: the Arm default)")
    ap.add_argument("--modes", nargs="+", choices=MODES, default=None,
                    help="configurations, each in its own process (default: default sequential fast-loops)")
    ap.add_argument("--fast-loops", action=argparse.BooleanOptionalAction, default=None,
                    help="only the fast-loops configuration (with --sequential: both settings) / leave it out")
    ap.add_argument("--sequential", action="store_true", help="only NPROC=1 (see --fast-loops)")
    ap.add_argument("--repeats", type=int, default=None, help="interleaved timing rounds (default 7, --quick 3)")
    default_py = "/tmp/soromox-venv/bin/python"
    ap.add_argument("--soromox-python", default=default_py if os.path.exists(default_py) else None,
                    help="interpreter that has soromox installed")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.points is None:
        from soro_spt.arm import DEFAULT_QUADRATURE_POINTS
        a.points = [DEFAULT_QUADRATURE_POINTS]
    a.pieces = a.pieces or ([1, 6] if a.quick else list(PIECES))
    a.repeats = a.repeats or (3 if a.quick else 7)
    if a.worker:
        print(json.dumps(worker(a.pieces, a.points, a.quick, a.repeats)))
        return
    if a.modes is None:
        if a.sequential or a.fast_loops:
            a.modes = ["+".join(m for m, on in (("sequential", a.sequential), ("fast-loops", a.fast_loops)) if on)]
        else:
            a.modes = ["default", "sequential"] + ([] if a.fast_loops is False else ["fast-loops"])
    note = (f"{datetime.date.today()} | {platform.processor() or platform.machine()}, {os.cpu_count()} cores | "
            f"x64 | paper_arm(N), K Gauss points per piece | RK4 in-loop, min of {a.repeats} interleaved rounds")
    print(note, flush=True)
    rows, versions = [], {}
    for mode in a.modes:
        t0 = time.perf_counter()
        r, versions = run_mode(mode, a)
        rows += r
        print(f"mode {mode}: {time.perf_counter() - t0:.0f} s (jax {versions['jax']}, jaxlib {versions['jaxlib']}, "
              f"soromox {versions['soromox']})", flush=True)
    _print_table(rows)
    _print_computed_torque(rows)
    _print_best(rows)
    if a.json:
        from experiments import records
        records.dump_json(a.json, {"note": note, "versions": versions, "fast_loops_flag": FAST_LOOPS,
                                    "rows": rows})


if __name__ == "__main__":
    main()
