"""Subprocess worker for the sweep tests (devices and processes are fixed at JAX start-up).

Usage: python tests/sweep_worker.py OUT_JSON SWEEP_DIR [--process I --port P] [--crash-after K]
                                     [--chunk-size C] [--layout vmap|map|auto]
Runs a damped-oscillator gain sweep (diffrax, closed form known) and writes the results.
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jax  # noqa: E402


def oscillator_member(m):
    """x'' + kd x' + kp x = 0, x(0) = 1: x at t = 2 s by Dopri5, and a status."""
    import diffrax
    import jax.numpy as jnp

    def f(t, y, args):
        return jnp.stack([y[1], -m["kd"] * y[1] - m["kp"] * y[0]])

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(f), diffrax.Dopri5(), 0.0, 2.0, 0.01, jnp.array([1.0, 0.0]),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12),
        max_steps=4096, throw=False)
    return {"x": sol.ys[-1, 0], "status": sol.result._value, "steps": sol.stats["num_steps"]}


def params():
    from soro_spt.sweep import grid

    return grid(kp=[1.0, 4.0, 9.0, 16.0, 25.0], kd=[0.5, 1.0, 3.0])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("sweep_dir")
    ap.add_argument("--process", type=int, default=None)
    ap.add_argument("--port", type=int, default=None)
    ap.add_argument("--crash-after", type=int, default=None)
    ap.add_argument("--chunk-size", type=int, default=None, help="default: the sweep's")
    ap.add_argument("--layout", default="auto")
    a = ap.parse_args()
    if a.process is not None:
        jax.distributed.initialize(coordinator_address=f"127.0.0.1:{a.port}",
                                   num_processes=2, process_id=a.process)
    jax.config.update("jax_enable_x64", True)
    from soro_spt.sweep import sweep

    def on_chunk(i, res):
        if a.crash_after is not None and i >= a.crash_after:
            os._exit(17)  # a hard kill: no cleanup, no exception handlers

    res = sweep(oscillator_member, params(), out_dir=a.sweep_dir, chunk_size=a.chunk_size,
                metadata={"model": "oscillator"}, progress=False, on_chunk=on_chunk,
                layout=a.layout)
    if jax.process_index() == 0 or a.process is not None:
        out = {k: v.tolist() for k, v in res.items()}
        out["info"] = res.info
        path = a.out if a.process in (None, 0) else a.out + f".{a.process}"
        with open(path, "w") as f:
            json.dump(out, f)


if __name__ == "__main__":
    main()
