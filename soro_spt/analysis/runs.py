"""Runs continued until they settle, joined into one :class:`~soro_spt.Solution`."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..simulate import SUCCESS, Solution, simulate
from .metrics import SETTLING_BAND

__all__ = ["simulate_until", "join", "restarted"]


def restarted(held, t1):
    """A controller's held pytree for a run that restarts its clock at 0 after ``t1`` s
    (held values that carry sample times shift them: ``held.restarted(t1)``; others
    are returned as they are).

    **Arguments:** ``held``: a :attr:`Solution.held`; ``t1``: the elapsed time (s).

    **Returns:** the held pytree to pass as ``simulate(..., held0=...)``.
    """
    shift = getattr(held, "restarted", None)
    return held if shift is None else shift(t1)


def join(parts) -> Solution:
    """Runs of one closed loop, each continuing from the last one's end, as one
    :class:`~soro_spt.Solution` (times offset by the earlier runs' horizons; the shared
    samples at the joins kept once; the first failure's status and time).

    **Arguments:** ``parts``: a non-empty sequence of concrete Solutions.

    **Returns:** a Solution over the whole span (``held``: the last run's).
    """
    parts = list(parts)
    if not parts or not all(isinstance(p, Solution) for p in parts):
        raise TypeError(f"join: parts must be a non-empty sequence of soro_spt.Solution, "
                        f"got {[type(p).__name__ for p in parts] or 'nothing'}")
    offsets = np.cumsum([0.0] + [float(p.ts[-1]) for p in parts[:-1]])

    def states(name):
        xs = [np.asarray(getattr(p, name)) for p in parts]
        return jnp.asarray(np.concatenate([xs[0]] + [x[1:] for x in xs[1:]]))

    def per_period(get):
        xs = [get(p) for p in parts]
        return None if xs[0] is None else jnp.asarray(np.concatenate([np.asarray(x) for x in xs]))

    ts = np.concatenate([np.asarray(parts[0].ts)] +
                        [np.asarray(p.ts)[1:] + o for p, o in zip(parts[1:], offsets[1:])])
    failed = [i for i, p in enumerate(parts) if int(p.status) != SUCCESS]
    first = parts[failed[0]] if failed else parts[-1]
    failure_time = (float(first.failure_time) + offsets[failed[0]] if failed
                    else float(first.failure_time))
    records = {k: per_period(lambda p, k=k: p.records[k]) for k in parts[0].records}
    return Solution(ts=jnp.asarray(ts), q=states("q"), qd=states("qd"),
                    u=per_period(lambda p: p.u), num_steps=per_period(lambda p: p.num_steps),
                    status=jnp.asarray(first.status), failure_time=jnp.asarray(failure_time),
                    failure_q=first.failure_q, failure_qd=first.failure_qd, records=records,
                    num_slow_steps=per_period(lambda p: p.num_slow_steps), held=parts[-1].held)


def simulate_until(arm, controller, reference, *, t1: float, confirm: float = 0.0,
                   cap: float = 2000.0, band: float = SETTLING_BAND, run=None, **settings):
    """Runs of ``t1`` s, each continuing from the last one's end (one compiled program),
    until the error ``max_i |q_i - q^d_i|`` has stayed inside ``band`` times its initial
    value for ``confirm`` s, a run fails, or the joined run reaches ``cap`` s.

    **Arguments:**

    - ``arm``, ``controller``, ``reference``: as :func:`soro_spt.simulate` (a set point:
      the error is measured against ``reference(0)``).
    - ``t1``: each run's horizon (s); ``confirm``: how long the error must have stayed
      inside the band (s; so a slow oscillation through the band does not count);
      ``cap``: simulated-time limit (s); ``band``: the fraction of the initial error.
    - ``run``: ``(q0, qd0, held0) -> Solution`` of one ``t1``-second run (e.g. a timed,
      precompiled one; ``None`` for the first run: the defaults); default
      ``soro_spt.simulate(arm, controller, reference, t1=t1, throw=False, **settings)``
      under ``eqx.filter_jit``.
    - ``settings``: :func:`soro_spt.simulate`'s keywords for the default ``run``.

    **Returns:** ``(joined, parts)``: :func:`join` of the runs and the runs themselves.
    """
    for name, v, lo in (("t1", t1, 0.0), ("cap", cap, 0.0)):
        if not (isinstance(v, (int, float)) and v > lo):
            raise ValueError(f"simulate_until: {name} must be a number > 0 (s), got {v!r}")
    if not (isinstance(confirm, (int, float)) and confirm >= 0):
        raise ValueError(f"simulate_until: confirm must be a number >= 0 (s), got {confirm!r}")
    if not (isinstance(band, (int, float)) and 0 < band < 1):
        raise ValueError(f"simulate_until: band must be in (0, 1), got {band!r}")
    if run is None:
        if "held0" in settings or "q0" in settings or "qd0" in settings:
            raise ValueError("simulate_until: pass the initial state through run=, not "
                             "q0/qd0/held0 settings")
        go = eqx.filter_jit(lambda q0, qd0, held0: simulate(
            arm, controller, reference, t1=t1, throw=False, q0=q0, qd0=qd0, held0=held0,
            **settings))
        run = lambda q0, qd0, held0: go(q0, qd0, held0)  # noqa: E731
    elif settings:
        raise ValueError(f"simulate_until: settings {sorted(settings)} are for the default "
                         f"run; with run= they belong in it")
    q_d = np.asarray(reference(0.0)[0])
    parts = [run(None, None, None)]
    q0 = np.asarray(parts[0].q[0])
    threshold = band * float(np.abs(q_d - q0).max())
    while int(parts[-1].status) == SUCCESS:
        joined = join(parts)
        end = float(joined.ts[-1])
        if end >= cap:
            break
        err = np.abs(np.asarray(joined.q) - q_d).max(-1)
        outside = np.flatnonzero(err > threshold)
        if not (outside.size and outside[-1] == err.size - 1):
            start = float(np.asarray(joined.ts)[0 if not outside.size else outside[-1] + 1])
            if end - start >= confirm:
                break
        last = parts[-1]
        parts.append(run(last.q[-1], last.qd[-1], restarted(last.held, float(last.ts[-1]))))
    return join(parts), parts
