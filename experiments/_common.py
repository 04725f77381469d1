"""Shared helpers of the regulation experiments: CLI, float64, timing, JSON, run records."""

from __future__ import annotations

import argparse
import json
import math
import os
import time


def enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


def parser(prog: str, doc: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=f"python -m experiments.{prog}", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small configuration for CI (< 1 min)")
    ap.add_argument("--json", default=None, metavar="PATH", help="write all numbers here")
    ap.add_argument("--out", default=f"out/{prog}", metavar="DIR",
                    help="folder for the PNG figures (default %(default)s)")
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    return ap


def write_json(path, payload):
    if not path:
        return
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    with open(path, "w") as f:
        json.dump(clean(payload), f, indent=1)


def clean(x):
    """JSON-safe: numpy/jax scalars to Python, non-finite floats to ``None``."""
    import numpy as np

    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if hasattr(x, "shape") and getattr(x, "shape", None) != ():
        return clean(np.asarray(x).tolist())
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


_COMPILED = {}


def compiled_run(fn, *args, repeat=1, key=None):
    """AOT-compile ``eqx.filter_jit(fn)`` for ``args``, then run it ``repeat`` times.

    Returns ``(result, compile_time, run_time)`` in seconds (run time after compilation,
    results blocked on; the median over the repeats). With a hashable ``key`` (naming
    ``fn`` and its static settings) the executable is kept for this process and reused
    for arguments of the same structure and shapes; ``compile_time`` is then 0.
    """
    import statistics

    import equinox as eqx
    import jax

    compiled = None
    if key is not None:
        leaves, treedef = jax.tree_util.tree_flatten(eqx.filter(args, eqx.is_array))
        key = (key, treedef, tuple((x.shape, x.dtype) for x in leaves))
        compiled = _COMPILED.get(key)
    t0 = time.perf_counter()
    if compiled is None:
        compiled = eqx.filter_jit(fn).lower(*args).compile()
        if key is not None:
            _COMPILED[key] = compiled
    compile_time = time.perf_counter() - t0
    times = []
    for _ in range(max(1, int(repeat))):
        t1 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t1)
    return out, compile_time, statistics.median(times)


def evaluation_weights(sol):
    """Per-period cost in dynamics evaluations (sample + FSAL restart + 6 per Dopri5 step)."""
    import numpy as np

    return 2.0 + 6.0 * np.asarray(sol.num_steps, float)


def time_to(sol, t, wall):
    """Wall time spent before simulated time ``t``: ``wall`` times the fraction of the
    dynamics evaluations (from the per-period step counts) spent before ``t``."""
    import numpy as np

    w = evaluation_weights(sol)
    if t is None or not np.isfinite(t):
        return None
    ts = np.asarray(sol.ts)[:-1]
    return float(wall * w[ts < t].sum() / w.sum())


def spt_setup(pieces, fast, kp, kd, strain, **arm_overrides):
    """The paper arm, the proximal partition, the SPT controller and the set point."""
    import jax.numpy as jnp

    import soro_spt
    from soro_spt.control import FastBackstepping, SetPoint, SPTController
    from soro_spt.partition import Partition

    arm = soro_spt.paper_arm(pieces, **arm_overrides)
    ctrl = SPTController(Partition.proximal(pieces, fast),
                         FastBackstepping(jnp.asarray(kp, float), jnp.asarray(kd, float)))
    return arm, ctrl, SetPoint.uniform(pieces, strain)


def run_record(sol, reference, compile_time, run_time, band=0.02, min_dwell=2.0):
    """Numbers of one run: settling time (inside the band for at least ``min_dwell`` s
    before the end), final error, steps, timings, wall time to settle."""
    import numpy as np

    from soro_spt import measures

    ts = float(measures.settling_time(sol, reference, band, min_dwell))
    settle = ts if np.isfinite(ts) else None
    steps = np.asarray(sol.num_steps)
    rec = dict(status=int(sol.status), settling_time=settle,
               final_error=float(measures.final_error(sol, reference)),
               horizon=float(sol.ts[-1]), periods=int(steps.size),
               integrator_steps=int(steps.sum()),
               max_steps_per_period=int(steps.max()),
               compile_time=compile_time, run_time=run_time,
               wall_time=time_to(sol, settle, run_time) if settle is not None else None)
    if sol.num_slow_steps is not None:
        rec["slow_integrator_steps"] = int(np.asarray(sol.num_slow_steps).sum())
    if sol.eps is not None:
        eps = np.asarray(sol.eps)
        rec["eps_range"] = [float(eps.min()), float(eps.max())]
    return rec


def simulate_spt_timed(arm, ctrl, reference, repeat=1, model=None, **kw):
    """``simulate_spt`` (``throw=False``) AOT-compiled and timed: ``(sol, compile_s, run_s)``.

    ``model``: the controller's arm (traced, like ``arm``); ``kw``: the static settings.
    """
    from soro_spt.simulate import simulate_spt

    kw = dict(dict(plant="full", hold="acceleration", rtol=1e-6, atol=1e-8, max_steps=4096), **kw)
    return compiled_run(
        lambda arm, ctrl, ref, model: simulate_spt(arm, ctrl, ref, throw=False, model=model, **kw),
        arm, ctrl, reference, model, repeat=repeat, key=("simulate_spt", tuple(sorted(kw.items()))))


def simulate_pd_timed(arm, ctrl, reference, repeat=1, **kw):
    """``simulate_pd`` (``throw=False``) AOT-compiled and timed: ``(sol, compile_s, run_s)``."""
    from soro_spt.simulate import simulate_pd

    kw = dict(dict(hold="acceleration", rtol=1e-6, atol=1e-8, max_steps=4096), **kw)
    return compiled_run(lambda arm, ctrl, ref: simulate_pd(arm, ctrl, ref, throw=False, **kw),
                        arm, ctrl, reference, repeat=repeat,
                        key=("simulate_pd", tuple(sorted(kw.items()))))
