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

__all__ = ["SCHEMA", "UNITS", "clean", "write_json", "command_line", "dump_json"]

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
    return dump_json(path, payload)


def dump_json(path, payload):
    """Write ``payload`` (:func:`clean`) to ``path`` as JSON (temp file + rename: never
    half a file; nothing when ``path`` is falsy); returns the cleaned payload."""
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
# One implementation, in the library (soro_spt.analysis.metrics), re-exported here for
# the programs; resolved on first use, so that importing this module does not import
# JAX before experiments.runtime.start_jax has configured it.

_FROM_ANALYSIS = ("SETTLING_BAND", "SETTLING_MIN_DWELL", "SETTLING_FLOOR_FACTOR", "settling_time",
                  "peak_torque", "metrics", "run_row", "evaluation_weights", "time_to")
__all__ += list(_FROM_ANALYSIS)  # resolved by __getattr__ below


def __getattr__(name):
    if name in _FROM_ANALYSIS:
        from soro_spt import analysis

        return getattr(analysis, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
