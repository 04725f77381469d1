"""The measures every experiment reports, under one settling rule.

:func:`settling_time` (inside ``SETTLING_BAND`` of the initial error until the end, for
at least ``SETTLING_MIN_DWELL`` s; with measurement noise the band is widened to
``SETTLING_FLOOR_FACTOR`` times the predicted noise floor where that is larger),
:func:`peak_torque`, :func:`metrics` (the three in pure JAX, to compute inside a compiled
run or a sweep member) and :func:`run_row` (the numbers of one concrete run, for tables
and JSON).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .. import measures
from ..arm import concrete
from ..simulate import STATUS_MESSAGES

__all__ = ["SETTLING_BAND", "SETTLING_MIN_DWELL", "SETTLING_FLOOR_FACTOR", "settling_time",
           "peak_torque", "metrics", "run_row", "evaluation_weights", "time_to", "wall_to",
           "steps_to", "stationary_error", "peak_strain", "plant_deviation",
           "finite_or_none"]

#: The settling rule of every experiment: inside ``SETTLING_BAND`` times the initial
#: error until the end of the run, and for at least ``SETTLING_MIN_DWELL`` seconds
#: (an oscillation passing through the band near the end is not settling).
SETTLING_BAND = 0.02
SETTLING_MIN_DWELL = 2.0
#: With measurement noise the error never enters a band below its noise floor: the band
#: is ``max(SETTLING_BAND * e0, SETTLING_FLOOR_FACTOR * floor)``, ``floor`` the predicted
#: stationary mean of ``max_i |q_i - q^d_i|`` (:func:`soro_spt.analysis.noise_floor`,
#: ``final_error``).
SETTLING_FLOOR_FACTOR = 3.0


def _check_rule(band, min_dwell, floor=0.0):
    c = concrete(jnp.asarray(floor))
    if c is not None and not (np.ndim(c) == 0 and np.isfinite(c) and c >= 0):
        raise ValueError(f"floor must be a number >= 0 (the predicted noise floor, strain), "
                         f"got {floor!r}")
    if not (isinstance(band, (int, float)) and 0 < band < 1):
        raise ValueError(f"band must be a number in (0, 1) (a fraction of the initial "
                         f"error), got {band!r}")
    if not (isinstance(min_dwell, (int, float)) and min_dwell >= 0):
        raise ValueError(f"min_dwell must be a number >= 0 (seconds), got {min_dwell!r}")


def _check_solution(sol, who):
    missing = [k for k in ("ts", "q", "u", "status") if not hasattr(sol, k)]
    if missing:
        raise TypeError(f"{who}: sol must be a soro_spt.Solution (or have ts, q, qd, u, "
                        f"status), got {type(sol).__name__} without {', '.join(missing)}")


def settling_time(sol, reference, band: float = SETTLING_BAND,
                  min_dwell: float = SETTLING_MIN_DWELL, floor=0.0):
    """:func:`soro_spt.measures.settling_time` under the experiments' rule (pure JAX).

    **Arguments:** ``sol``: a :class:`~soro_spt.Solution`; ``reference``: its set point;
    ``band``: the fraction of the initial error; ``min_dwell``: seconds inside the band
    at the end at least; ``floor``: the predicted noise floor (strain; 0 without noise):
    the band is at least ``SETTLING_FLOOR_FACTOR * floor``.

    **Returns:** the first time after which the error stays inside the band to the end
    (``nan`` if never, if not for ``min_dwell`` s, or for a failed run).
    """
    _check_solution(sol, "settling_time")
    _check_rule(band, min_dwell, floor)
    return measures.settling_time(sol, reference, band, min_dwell,
                                  SETTLING_FLOOR_FACTOR * jnp.asarray(floor))


def peak_torque(sol):
    """``max |u_i|`` over the run's finite samples (pure JAX).

    **Arguments:** ``sol``: a :class:`~soro_spt.Solution`.

    **Returns:** a scalar, ``nan`` if no sample is finite.
    """
    _check_solution(sol, "peak_torque")
    u = jnp.abs(sol.u)
    m = jnp.max(jnp.where(jnp.isfinite(u), u, -jnp.inf))
    return jnp.where(jnp.isfinite(m), m, jnp.nan)


def metrics(sol, reference, band: float = SETTLING_BAND,
            min_dwell: float = SETTLING_MIN_DWELL, floor=0.0) -> dict:
    """The three numbers every experiment reports of a run (pure JAX: compute them
    inside the compiled simulation rather than compiling each measure on its own).

    **Arguments:** as :func:`settling_time`.

    **Returns:** ``{settling_time, final_error, peak_torque}`` (scalars; ``nan`` settling
    and final error for a failed run).
    """
    return dict(settling_time=settling_time(sol, reference, band, min_dwell, floor),
                final_error=measures.final_error(sol, reference), peak_torque=peak_torque(sol))


def stationary_error(sol, reference, after: float) -> dict:
    """The error once the loop is stationary (e.g. at its noise floor): the mean and the
    largest of ``max_i |q_i - q^d_i|`` over the samples at ``t >= after``.

    **Arguments:** ``sol``: a concrete :class:`~soro_spt.Solution`; ``reference``: its set
    point; ``after``: the first time counted (s), ``0 <= after <`` the horizon.

    **Returns:** ``{mean_error, largest_error}`` (floats; ``nan`` where no sample is
    finite, as after a failure).
    """
    _check_solution(sol, "stationary_error")
    ts = np.asarray(sol.ts)
    try:
        a = float(after)
    except (TypeError, ValueError):
        raise ValueError(f"stationary_error: after must be a time in s, got {after!r}") from None
    if not (np.isfinite(a) and 0 <= a < ts[-1]):
        raise ValueError(f"stationary_error: after must be a time in [0, {ts[-1]:g}) s (the "
                         f"run's horizon), got {after!r}")
    err = np.asarray(measures.strain_error(sol, reference))[ts >= a]
    finite = err[np.isfinite(err)]
    if finite.size == 0:
        return dict(mean_error=float("nan"), largest_error=float("nan"))
    return dict(mean_error=float(finite.mean()), largest_error=float(finite.max()))


def peak_strain(sol, components) -> tuple[float, float]:
    """The largest ``|q|`` of some strain components over every piece and sample, and
    when: e.g. ``components=(0, 1)``, the bending ``kappa_x, kappa_y`` out of the plane of
    a load, set point and start that bend only about ``z``, zero by symmetry until a
    perturbation grows.

    **Arguments:** ``sol``: a concrete :class:`~soro_spt.Solution` (6 strains per piece);
    ``components``: indices in ``0..5`` (``kappa_x, kappa_y, kappa_z, nu_x, nu_y, nu_z``).

    **Returns:** ``(peak, time)`` (floats; ``(nan, nan)`` where no sample is finite).
    """
    _check_solution(sol, "peak_strain")
    comps = tuple(components) if np.ndim(components) else (components,)
    if not comps or any(not isinstance(c, (int, np.integer)) or not 0 <= c < 6 for c in comps):
        raise ValueError(f"peak_strain: components must be strain indices in 0..5, got "
                         f"{components!r}")
    q = np.asarray(sol.q)
    if q.ndim != 2 or q.shape[1] % 6:
        raise ValueError(f"peak_strain: sol.q must be (samples, 6 * pieces), got {q.shape}")
    a = np.abs(q.reshape(q.shape[0], -1, 6)[:, :, list(comps)]).reshape(q.shape[0], -1)
    a = np.where(np.isfinite(a), a, -np.inf).max(axis=1)
    if not np.isfinite(a).any():
        return float("nan"), float("nan")
    k = int(np.argmax(a))
    return float(a[k]), float(np.asarray(sol.ts)[k])


def evaluation_weights(sol) -> np.ndarray:
    """Per-period cost in dynamics evaluations, roughly: the sample (with the solver's
    first stage, from the sample's terms or its own) + 6 per Dopri5 step.

    **Arguments:** ``sol``: a concrete :class:`~soro_spt.Solution`.

    **Returns:** ``(n,)`` floats.
    """
    _check_solution(sol, "evaluation_weights")
    return 2.0 + 6.0 * np.asarray(sol.num_steps, float)


def time_to(sol, t, wall):
    """Wall time spent before simulated time ``t``: ``wall`` times the share of the
    dynamics evaluations (:func:`evaluation_weights`) spent before ``t``.

    **Arguments:** ``sol``: a concrete run; ``t``: simulated time (s) or ``None``;
    ``wall``: the run's wall time (s).

    **Returns:** seconds, or ``None`` when ``t`` is ``None`` or not finite.
    """
    if t is None or not np.isfinite(t):
        return None
    w = evaluation_weights(sol)
    ts = np.asarray(sol.ts)[:-1]
    return float(wall * w[ts < t].sum() / w.sum())


def wall_to(parts, walls, t):
    """Wall time spent before simulated time ``t`` over runs joined end to end (as
    :func:`~soro_spt.analysis.join` joins them): the runs that end before ``t``, and of
    the run containing it :func:`time_to` its share.

    **Arguments:** ``parts``: the concrete runs; ``walls``: their wall times (s); ``t``:
    simulated time on the joined clock (s) or ``None``.

    **Returns:** seconds, or ``None`` when ``t`` is ``None`` or not finite.
    """
    if t is None or not np.isfinite(t):
        return None
    total, offset = 0.0, 0.0
    for sol, wall in zip(parts, walls):
        end = float(sol.ts[-1])
        if end + offset > t + 1e-9:  # (1e-9: a sample time on the joined clock)
            return total + time_to(sol, t - offset - 1e-9, wall)
        total += wall
        offset += end
    return total


def steps_to(sol, t) -> int:
    """Integrator steps before simulated time ``t`` (all of them when ``t`` is ``None``).

    **Arguments:** ``sol``: a concrete run (e.g. :func:`~soro_spt.analysis.join`-ed);
    ``t``: simulated time (s) or ``None``.
    """
    steps = np.asarray(sol.num_steps)
    if t is None:
        return int(steps.sum())
    return int(steps[np.asarray(sol.ts)[:-1] < t - 1e-9].sum())


def finite_or_none(x):
    """``float(x)``, or ``None`` when it is not finite (a row's "never" / "failed")."""
    v = float(x)
    return v if np.isfinite(v) else None


def run_row(sol, reference, compile_time=None, run_time=None, *, band: float = SETTLING_BAND,
            min_dwell: float = SETTLING_MIN_DWELL, measured=None, **labels) -> dict:
    """The numbers of one concrete run, for a table row or JSON.

    **Arguments:** ``sol``, ``reference``, ``band``, ``min_dwell``: as :func:`metrics`;
    ``compile_time``, ``run_time``: wall times (s) or ``None``; ``measured``:
    :func:`metrics` of this run already computed (the same rule); ``labels``: put first.

    **Returns:** a dict: ``labels``, then status and its message, settling time
    (``None`` when it never settles), final error, peak torque, horizon, periods,
    integrator steps, timings and the wall time to settle; ``failure_time`` when it
    failed, ``slow_integrator_steps`` for the decomposed plant.
    """
    _check_solution(sol, "run_row")
    m = metrics(sol, reference, band, min_dwell) if measured is None else measured
    status = int(sol.status)
    settle = finite_or_none(m["settling_time"])
    steps = np.asarray(sol.num_steps)
    row = dict(labels)
    row.update(status=status, status_message=STATUS_MESSAGES.get(status, "unknown"),
               settling_time=settle, final_error=finite_or_none(m["final_error"]),
               peak_torque=finite_or_none(m["peak_torque"]), horizon=float(sol.ts[-1]),
               periods=int(steps.size), integrator_steps=int(steps.sum()),
               max_steps_per_period=int(steps.max()), compile_time=compile_time,
               run_time=run_time,
               wall_time=time_to(sol, settle, run_time) if run_time is not None else None)
    if status != 0:
        row["failure_time"] = finite_or_none(sol.failure_time)
    if getattr(sol, "num_slow_steps", None) is not None:
        row["slow_integrator_steps"] = int(np.asarray(sol.num_slow_steps).sum())
    eps = getattr(sol, "records", {}).get("eps") if hasattr(sol, "records") else None
    if eps is not None:
        eps = np.asarray(eps)
        row["eps_range"] = [float(eps.min()), float(eps.max())]
    return row


def plant_deviation(full, decomposed, slow_every: int) -> dict:
    """How far the decomposed plant's run is from the full plant's (the same controller,
    reference and schedule): the largest strain difference over the run, at the slow
    samples (where both plants start a slow period on the same footing; in between the
    decomposed scheme holds the slow state frozen) and at the end.

    **Arguments:** ``full``, ``decomposed``: concrete :class:`~soro_spt.Solution` runs on
    the same time grid; ``slow_every``: fast periods per slow period.

    **Returns:** ``max_abs_strain_deviation``, ``max_abs_deviation_at_slow_samples``,
    ``final_deviation`` (floats, strain units).
    """
    qf, qd = np.asarray(full.q), np.asarray(decomposed.q)
    if qf.shape != qd.shape:
        raise ValueError(f"plant_deviation: the runs must share their time grid, got q of "
                         f"shapes {qf.shape} and {qd.shape}")
    if not (isinstance(slow_every, int) and slow_every >= 1):
        raise ValueError(f"plant_deviation: slow_every must be an integer >= 1, got "
                         f"{slow_every!r}")
    edges = np.arange(0, qf.shape[0], slow_every)
    return dict(max_abs_strain_deviation=float(np.abs(qf - qd).max()),
                max_abs_deviation_at_slow_samples=float(np.abs(qf[edges] - qd[edges]).max()),
                final_deviation=float(np.abs(qf[-1] - qd[-1]).max()))
