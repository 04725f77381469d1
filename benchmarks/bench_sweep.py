"""Sweep and gradient throughput on the 6-piece paper arm (SPT, experiment 1's set point).

    python -m benchmarks.bench_sweep                 # batches 1, 64, 256; t1 = 1 s
    python -m benchmarks.bench_sweep --quick         # batches 1, 16, 64
    python -m benchmarks.bench_sweep --batches 64 256 --parts throughput
    python -m benchmarks.bench_sweep --devices 2     # 2 host devices (CPU)
    python -m benchmarks.bench_sweep --devices 2 --device-counts 1 2 --batches 64 256 \
        --parts throughput                           # 1 and 2 devices, interleaved
    python -m benchmarks.bench_sweep --json out/bench_sweep.json

Prints members per second per batch size (the best and the median of
interleaved timing rounds, and the process's CPU seconds per member, which
other jobs on the machine disturb less than wall time), for each sweep layout (``vmap``:
``jit(vmap(member_fn))`` per chunk; ``map``: ``lax.map`` of un-vmapped members
per device) and chunking (``default``: the sweep's default chunk size, 4
members per device; ``batch``: the whole batch in one chunk), compilation
excluded; then (``--parts``) the speed-up over a Python loop of single jitted
runs, the throughput of the default layout with 1 and 2 host devices
(subprocesses with XLA_FLAGS=--xla_force_host_platform_device_count), and the
cost of one reverse-mode gradient of J relative to one forward run.
A benchmark, not a test: numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from experiments import records

PARTS = ("throughput", "loop", "scaling", "gradient")


def _parse(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=None)
    ap.add_argument("--layouts", nargs="+", choices=["vmap", "map"], default=["vmap", "map"])
    ap.add_argument("--chunks", nargs="+", choices=["default", "batch"],
                    default=["default", "batch"],
                    help="chunk sizes: the sweep's default, or the whole batch in one chunk")
    ap.add_argument("--devices", type=int, default=None,
                    help="host devices (sets XLA_FLAGS before JAX starts; CPU only)")
    ap.add_argument("--device-counts", type=int, nargs="+", default=None,
                    help="shard over the first K devices, for each K (default: all)")
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    ap.add_argument("--repeats", type=int, default=None,
                    help="interleaved timing rounds per batch (default 3; --quick 1)")
    ap.add_argument("--t1", type=float, default=1.0, help="horizon per member, s")
    ap.add_argument("--pieces", type=int, default=6)
    ap.add_argument("--fast", type=int, default=4)
    ap.add_argument("--loop", type=int, default=None, help="members in the loop of single runs")
    ap.add_argument("--scaling-batch", type=int, default=None, help="batch for the device scaling")
    ap.add_argument("--fast-loops", action=argparse.BooleanOptionalAction, default=True,
                    help="XLA:CPU's small-loop option (a closed loop without custom calls "
                         "compiled into one kernel; docs/performance.md; default on)")
    ap.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--_throughput", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.batches is None:
        a.batches = [1, 16, 64] if a.quick else [1, 64, 256]
    a.loop = a.loop or (16 if a.quick else 64)
    a.repeats = a.repeats or (1 if a.quick else 3)
    a.scaling_batch = a.scaling_batch or (32 if a.quick else 128)
    return a


def _setup(a):
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import soro_spt
    from experiments.sweep_gains import member_function
    from soro_spt.control import SetPoint
    from soro_spt.partition import Partition

    cfg = argparse.Namespace(t1=a.t1, h_fast=0.01, slow_every=10, rtol=1e-6, atol=1e-8,
                             max_steps=4096, band=0.02)
    arm = soro_spt.paper_arm(a.pieces)
    ref = SetPoint.uniform(a.pieces, [0.0, 0.0, 0.0, 1.0, 0.5, 0.0])
    fn = member_function("spt", arm, Partition.proximal(a.pieces, a.fast), ref, cfg)

    def batch(n, seed=0):
        rng = np.random.default_rng(seed)
        return {"kp": np.exp(rng.uniform(np.log(2.0), np.log(20.0), n)),
                "kd": np.exp(rng.uniform(np.log(0.2), np.log(2.0), n))}

    return fn, batch


def _warm(fn, params, layout="auto", chunk_size=None, devices=None):
    """Compile and warm up the kernel a sweep of ``params`` uses: one chunk's worth
    of members is the same padded chunk, so the same compiled kernel."""
    from soro_spt.sweep import default_chunk_size, sweep

    chunk = min(len(params["kp"]), chunk_size or default_chunk_size(devices))
    sweep(fn, {k: v[:chunk] for k, v in params.items()}, chunk_size=chunk, layout=layout,
          devices=devices, progress=False)
    return chunk


def _timed(fn, params, layout="auto", chunk_size=None, devices=None):
    """Wall time of one sweep of ``params`` (after :func:`_warm`), the CPU time of
    this process over it (all threads) and its result."""
    from soro_spt.sweep import sweep

    c, t = time.process_time(), time.perf_counter()
    res = sweep(fn, params, chunk_size=chunk_size, layout=layout, devices=devices,
                progress=False)
    return time.perf_counter() - t, time.process_time() - c, res


def _throughput(fn, params, layout="auto", chunk_size=None):
    """Members per second of the sharded sweep, compilation excluded."""
    import jax

    chunk = _warm(fn, params, layout, chunk_size)
    dt, _, res = _timed(fn, params, layout, chunk)
    return len(params["kp"]) / dt, dt, len(jax.devices()), res


def main(argv=None):
    a = _parse(argv)
    if a.devices is not None and "jax" in sys.modules:
        raise SystemExit("--devices must be set before JAX starts (run as a fresh process)")
    from experiments import runtime

    runtime.start_jax(a, host_devices=a.devices, fast_loops=a.fast_loops)
    if a._throughput is not None:  # child process for the device-scaling runs
        fn, batch = _setup(a)
        mps, dt, ndev, res = _throughput(fn, batch(a._throughput))
        print(json.dumps({"members_per_s": mps, "seconds": dt, "devices": ndev,
                          "layout": res.info["layout"], "chunk_size": res.info["chunk_size"]}))
        return
    fn, batch = _setup(a)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from soro_spt.sweep import default_chunk_size, default_layout

    out = {"pieces": a.pieces, "t1": a.t1, "fast_loops": a.fast_loops, "device": str(jax.devices()[0]),
           "device_kind": jax.devices()[0].device_kind, "devices": len(jax.devices()),
           "default_layout": default_layout(), "default_chunk_size": default_chunk_size(),
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "nproc": os.environ.get("NPROC"),
           "batches": []}
    print(f"SPT sweep, {a.pieces} pieces, t1 = {a.t1} s, h_f = 0.01 s, m = 10; "
          f"devices: {jax.devices()}; default layout {default_layout()}, "
          f"default chunk {default_chunk_size()}")
    if "throughput" in a.parts:
        # Per batch: every (layout, devices, chunk) configuration compiled and
        # warmed up first, then timed in interleaved rounds (the machine's load
        # drifts; the best round is the least disturbed, the median the typical
        # one). A configuration on fewer devices than the process has shards over
        # the first ones (the same kernels as in a process with that many).
        counts = a.device_counts or [len(jax.devices())]
        print(f"{'batch':>6} {'layout':>6} {'dev':>3} {'chunk':>6} {'best m/s':>9} "
              f"{'median':>7} {'s/member':>9} {'cpu s/member':>12} {'steps':>6}")
        for n in a.batches:
            p = batch(n)
            configs = []
            for layout in a.layouts:
                for k in counts:
                    if layout == "vmap" and k > 1 and jax.devices()[0].platform == "cpu":
                        print(f"(vmap on {k} CPU devices skipped: it deadlocks in batched "
                              "LAPACK calls, docs/sweeps.md)")
                        continue
                    for chunks in a.chunks:
                        cs = n if chunks == "batch" else min(n, 4 * k)
                        if (layout, k, cs) not in configs:
                            configs.append((layout, k, cs))
            for layout, k, cs in configs:
                _warm(fn, p, layout, cs, jax.devices()[:k])
            times = {c: [] for c in configs}
            cpu = {c: [] for c in configs}
            steps = {}
            for _ in range(a.repeats):
                for c in configs:
                    dt, dc, res = _timed(fn, p, c[0], c[2], jax.devices()[:c[1]])
                    times[c].append(dt)
                    cpu[c].append(dc)
                    steps[c] = float(np.mean(res["steps"]))
            for c, ts in times.items():
                layout, k, cs = c
                best, med = n / min(ts), n / float(np.median(ts))
                cpu_m = min(cpu[c]) / n
                out["batches"].append({"batch": n, "layout": layout, "devices": k,
                                       "chunk_size": cs, "members_per_s": best,
                                       "members_per_s_median": med, "wall_times": ts,
                                       "cpu_times": cpu[c], "cpu_s_per_member": cpu_m,
                                       "mean_steps": steps[c]})
                print(f"{n:6d} {layout:>6} {k:3d} {cs:6d} {best:9.2f} {med:7.2f} "
                      f"{1 / best:9.4f} {cpu_m:12.4f} {steps[c]:6.0f}", flush=True)

    if "loop" in a.parts:
        # Python loop of single jitted runs versus one sweep of the same members.
        single = jax.jit(fn)
        p = batch(a.loop, seed=1)
        first = {k: jnp.asarray(v[0]) for k, v in p.items()}
        jax.block_until_ready(single(first))
        t = time.perf_counter()
        for i in range(a.loop):
            jax.block_until_ready(single({k: jnp.asarray(v[i]) for k, v in p.items()}))
        loop_dt = time.perf_counter() - t
        sw_mps, sw_dt, _, res = _throughput(fn, p)
        out["loop"] = {"members": a.loop, "loop_wall_time": loop_dt, "sweep_wall_time": sw_dt,
                       "sweep_layout": res.info["layout"], "speedup": loop_dt / sw_dt}
        print(f"\nloop of {a.loop} single runs: {loop_dt:.2f} s; sweep ({res.info['layout']}, "
              f"chunk {res.info['chunk_size']}): {sw_dt:.2f} s; speed-up {loop_dt / sw_dt:.2f}x")

    if "scaling" in a.parts:
        # Device scaling: fresh processes with 1 and 2 host devices, same batch.
        scaling = {}
        for k in (1, 2):
            env = {key: v for key, v in os.environ.items() if key != "XLA_FLAGS"}
            cmd = [sys.executable, "-m", "benchmarks.bench_sweep", "--t1", str(a.t1),
                   "--pieces", str(a.pieces), "--fast", str(a.fast), "--devices", str(k),
                   "--_throughput", str(a.scaling_batch),
                   "--fast-loops" if a.fast_loops else "--no-fast-loops"]
            r = subprocess.run(cmd, env=env, capture_output=True, text=True,
                               cwd=os.path.join(os.path.dirname(__file__), ".."))
            if r.returncode != 0:
                print(r.stderr[-2000:])
                continue
            scaling[k] = json.loads(r.stdout.strip().splitlines()[-1])
        if 1 in scaling and 2 in scaling:
            ratio = scaling[2]["members_per_s"] / scaling[1]["members_per_s"]
            out["scaling"] = {"batch": a.scaling_batch, "one_device": scaling[1],
                              "two_devices": scaling[2], "ratio": ratio}
            print(f"host devices, batch {a.scaling_batch}, default layouts: 1 -> "
                  f"{scaling[1]['members_per_s']:.2f} members/s ({scaling[1]['layout']}), 2 -> "
                  f"{scaling[2]['members_per_s']:.2f} members/s ({scaling[2]['layout']}) "
                  f"({ratio:.2f}x)")

    if "gradient" not in a.parts:
        records.dump_json(a.json, out)
        return
    # Gradient of J (reverse mode through the closed loop) versus one forward run.
    from experiments.tune_gains import PAPER_GAINS, closed_loop
    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS

    cfg = argparse.Namespace(pieces=a.pieces, fast=a.fast, t1=a.t1, h_fast=0.01,
                             slow_every=10, rtol=1e-8, atol=1e-10, max_steps=16)
    run, ref = closed_loop(cfg)
    cost = lambda g: measures.cost(run(g), ref, **DEFAULT_COST_WEIGHTS)  # noqa: E731
    g = {k: jnp.asarray(v) for k, v in PAPER_GAINS.items()}
    fwd, vg = jax.jit(cost), jax.jit(jax.value_and_grad(cost))
    timings = {}
    for name, f in (("forward", fwd), ("gradient", vg)):
        t = time.perf_counter()
        jax.block_until_ready(f(g))
        compile_s = time.perf_counter() - t
        runs = []
        for _ in range(3):
            t = time.perf_counter()
            jax.block_until_ready(f(g))
            runs.append(time.perf_counter() - t)
        timings[name] = {"compile_and_first": compile_s, "run": sorted(runs)[1]}
    ratio = timings["gradient"]["run"] / timings["forward"]["run"]
    out["gradient"] = {**timings, "ratio": ratio}
    print(f"\ngradient of J (3 gains) {timings['gradient']['run']:.3f} s vs forward "
          f"{timings['forward']['run']:.3f} s: {ratio:.2f}x (max_steps 16 per fast period)")
    records.dump_json(a.json, out)


if __name__ == "__main__":
    main()
