"""Times soromox's spatial PCS forward dynamics; run by bench_dynamics in soromox's own interpreter.

Usage: python _soromox_runner.py N [N ...] --points K [--repeats R] [--quick]. Prints one JSON
object: per N the compile time and the cost per evaluation: median and min of the repeats
(wall clock) and the min of the process CPU time (all threads).
The arm is soro_spt's paper preset as far as soromox models it (2 m in N equal
pieces, r = 0.1 m, E = 110 kPa, nu = 0.45, eta_v = 3 kPa s, rho = 2000, gravity
along world -x); soromox has no drag, buoyancy or tip load. Same RK4 rollout
(dt = 1e-3) as bench_dynamics, timed per forward-dynamics evaluation.
"""

from __future__ import annotations

import argparse
import inspect
import json
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import soromox  # noqa: E402
from soromox.systems.components.links import LinkSpec  # noqa: E402
from soromox.systems.pcs.structures import PCSStructure  # noqa: E402


def robot(n, points):
    # soromox 0.5 builds have named the straight reference strain either way.
    key = "reference_strain" if "reference_strain" in inspect.signature(LinkSpec.circular).parameters else "rest_strain"
    links = [LinkSpec.circular(length=2.0 / n, radius=0.1, density=2000.0,
                               **{key: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]},
                               young_modulus=110e3, poisson_ratio=0.45,
                               material_damping_coefficient=3e3) for _ in range(n)]
    return soromox.PCS.from_links(links, structure=PCSStructure(num_gauss_points=points),
                                  gravity=jnp.array([-9.81, 0.0, 0.0]))


def measure(n, points, quick, repeats):
    sys = robot(n, points)
    dof = 6 * n
    q0 = jnp.tile(jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), n) + 0.01
    y0 = jnp.concatenate([q0, jnp.zeros(dof), jnp.zeros(sys.state_size - 2 * dof)])
    f = lambda y: sys.forward_dynamics(0.0, y)  # noqa: E731
    dt, steps = 1e-3, (200 if quick else 1000)

    @jax.jit
    def rollout(y):
        def step(y, _):
            k1 = f(y)
            k2 = f(y + 0.5 * dt * k1)
            k3 = f(y + 0.5 * dt * k2)
            k4 = f(y + dt * k3)
            return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None
        return jax.lax.scan(step, y, None, length=steps)[0]

    t0 = time.perf_counter()
    jax.block_until_ready(rollout(y0))
    compile_s = time.perf_counter() - t0
    ts, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(rollout(y0))
        ts.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    per = 1e6 / (4 * steps)
    return {"N": n, "points": points, "compile_s": compile_s,
            "in_loop_us": float(np.median(ts)) * per, "in_loop_min_us": float(np.min(ts)) * per,
            "in_loop_cpu_us": float(np.min(cpu)) * per}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("N", type=int, nargs="+")
    ap.add_argument("--points", type=int, required=True)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    print(json.dumps({"version": soromox.__version__, "jax": jax.__version__,
                      "results": [measure(n, a.points, a.quick, a.repeats) for n in a.N]}))
