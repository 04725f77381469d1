"""One JSON schema for every experiment and benchmark, written atomically.

Top level (``SCHEMA`` = 1)::

    {"schema": 1, "experiment": "compare_pd", "command": "python -m ...",
     "config": {...},            # everything that produced the numbers
     "units": {"settling_time": "s", ...},
     "rows": [{...}, ...],       # one record per run / member / configuration
     ...}                        # experiment-specific extras (figures, totals)

Non-finite floats are written as ``null``. Documented in docs/results.md.

The measures of a run follow one rule everywhere: :func:`settling_time` (inside
``SETTLING_BAND`` of the initial error until the end, for at least
``SETTLING_MIN_DWELL`` s), :func:`metrics` (pure JAX, to compute inside a compiled
run or a sweep member) and :func:`run_row` (the row of one concrete run).
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile

__all__ = ["SCHEMA", "UNITS", "SETTLING_BAND", "SETTLING_MIN_DWELL", "clean", "write_json",
           "command_line", "settling_time", "peak_torque", "metrics", "run_row",
           "evaluation_weights", "time_to"]

#: The settling rule of every experiment: inside ``SETTLING_BAND`` times the initial
#: error until the end of the run, and for at least ``SETTLING_MIN_DWELL`` seconds
#: (an oscillation passing through the band near the end is not settling).
SETTLING_BAND = 0.02
SETTLING_MIN_DWELL = 2.0

SCHEMA = 1

#: Units of the quantities that appear in rows (a row key not listed is dimensionless
#: or self-describing).
UNITS = {
    "settling_time": "s (simulated)", "settling_time_estimate": "s (simulated)",
    "final_error": "strain units (rad/m for curvatures, 1 for stretch/shear), max over entries",
    "peak_torque": "generalised force, max abs entry over the run (N m^2 on curvature "
                   "strains, N m on stretch and shear strains)",
    "wall_time": "s (wall clock)", "compile_time": "s (wall clock)", "run_time": "s (wall clock)",
    "horizon": "s (simulated)", "h_fast": "s", "h_slow": "s", "t1": "s", "delay": "s",
    "spectral_radius": "1", "members_per_second": "1/s", "us_per_eval": "us",
    "cost": "strain^2 s (J = int e^T Q e + e_dot^T R e_dot + r u^T u dt, weights in config)",
    "tau": "s", "min_dwell": "s", "band": "1 (fraction of the initial error)",
    "status": "code: 0 success, 1 step budget exhausted, 2 non-finite state, 3 solver failed",
    "failure_time": "s (simulated; start of the failing period)",
    "max_abs_strain_deviation": "strain units, max over entries and samples",
}


def clean(x):
    """JSON-safe: numpy/jax scalars and arrays to Python, non-finite floats to ``None``."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if hasattr(x, "shape") and getattr(x, "shape", None) != ():
        import numpy as np

        return clean(np.asarray(x).tolist())
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def command_line(prog: str, argv=None) -> str:
    args = sys.argv[1:] if argv is None else list(argv)
    return f"python -m {prog}" + (" " + " ".join(args) if args else "")


def write_json(path, *, experiment: str, command: str, config: dict, rows: list,
               units: dict | None = None, **extra) -> dict:
    """Write the schema above to ``path`` (temp file + rename: never half a file).

    Returns the payload (also when ``path`` is ``None``: nothing is written).
    """
    used = {k for r in rows for k in (r if isinstance(r, dict) else {})}
    payload = {"schema": SCHEMA, "experiment": experiment, "command": command,
               "config": config,
               "units": dict({k: v for k, v in UNITS.items() if k in used}, **(units or {})),
               "rows": rows, **extra}
    payload = clean(payload)
    if not path:
        return payload
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(payload, f, indent=1)
            f.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return payload


# ---------------------------------------------------------------- measures of a run

def settling_time(sol, reference, band: float = SETTLING_BAND,
                  min_dwell: float = SETTLING_MIN_DWELL):
    """:func:`soro_spt.measures.settling_time` under the experiments' rule (pure JAX)."""
    from soro_spt import measures

    return measures.settling_time(sol, reference, band, min_dwell)


def peak_torque(sol):
    """``max |u_i|`` over the run's finite samples (pure JAX; ``nan`` if none is finite)."""
    import jax.numpy as jnp

    u = jnp.abs(sol.u)
    m = jnp.max(jnp.where(jnp.isfinite(u), u, -jnp.inf))
    return jnp.where(jnp.isfinite(m), m, jnp.nan)


def metrics(sol, reference, band: float = SETTLING_BAND, min_dwell: float = SETTLING_MIN_DWELL):
    """``{settling_time, final_error, peak_torque}`` of a run (pure JAX: compute it inside
    the compiled simulation to avoid compiling each measure on its own)."""
    from soro_spt import measures

    return dict(settling_time=settling_time(sol, reference, band, min_dwell),
                final_error=measures.final_error(sol, reference), peak_torque=peak_torque(sol))


def evaluation_weights(sol):
    """Per-period cost in dynamics evaluations, roughly: the sample (with the solver's first
    stage, from the sample's terms or its own) + 6 per Dopri5 step."""
    import numpy as np

    return 2.0 + 6.0 * np.asarray(sol.num_steps, float)


def time_to(sol, t, wall):
    """Wall time spent before simulated time ``t``: ``wall`` times the fraction of the
    dynamics evaluations (from the per-period step counts) spent before ``t``."""
    import numpy as np

    if t is None or not np.isfinite(t):
        return None
    w = evaluation_weights(sol)
    ts = np.asarray(sol.ts)[:-1]
    return float(wall * w[ts < t].sum() / w.sum())


def run_row(sol, reference, compile_time=None, run_time=None, *, band: float = SETTLING_BAND,
            min_dwell: float = SETTLING_MIN_DWELL, measured=None, **labels) -> dict:
    """The numbers of one concrete run: ``labels`` first, then status, settling time
    (``None`` when it never settles), final error, peak torque, steps, timings and the
    wall time to settle. ``measured``: :func:`metrics` already computed (same rule)."""
    import numpy as np

    from soro_spt.simulate import STATUS_MESSAGES

    def num(x):
        v = float(x)
        return v if np.isfinite(v) else None

    m = metrics(sol, reference, band, min_dwell) if measured is None else measured
    status = int(sol.status)
    settle = num(m["settling_time"])
    steps = np.asarray(sol.num_steps)
    row = dict(labels)
    row.update(status=status, status_message=STATUS_MESSAGES.get(status, "unknown"),
               settling_time=settle, final_error=num(m["final_error"]),
               peak_torque=num(m["peak_torque"]), horizon=float(sol.ts[-1]),
               periods=int(steps.size), integrator_steps=int(steps.sum()),
               max_steps_per_period=int(steps.max()), compile_time=compile_time,
               run_time=run_time,
               wall_time=time_to(sol, settle, run_time) if run_time is not None else None)
    if status != 0:
        row["failure_time"] = num(sol.failure_time)
    if sol.num_slow_steps is not None:
        row["slow_integrator_steps"] = int(np.asarray(sol.num_slow_steps).sum())
    if sol.eps is not None:
        eps = np.asarray(sol.eps)
        row["eps_range"] = [float(eps.min()), float(eps.max())]
    return row
