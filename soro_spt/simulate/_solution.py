r"""What a closed-loop run returns: :class:`Solution`, status codes, failures."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Solution", "SimulationError", "raise_if_failed", "Failure", "Status",
           "SUCCESS", "MAX_STEPS", "NONFINITE", "SOLVER_FAILED", "STATUS_MESSAGES"]


class Status(eqx.Enumeration):
    """How a closed-loop run ended, each item with its message (as diffrax's ``RESULTS``).

    ``Solution.status`` holds the item's integer code (a plain array: it vmaps, writes
    to JSON and NumPy files); :attr:`Solution.result` is the item itself, so that
    ``sol.result == Status.max_steps`` and ``Status[sol.result]`` (the message) read as
    diffrax's do. The codes: ``success`` 0, ``max_steps`` 1, ``nonfinite`` 2,
    ``solver_failed`` 3 (:data:`SUCCESS`, ...).
    """

    success = "success"
    max_steps = ("the integrator step budget (max_steps per period) was exhausted (a "
                 "differentiated run caps an explicit solver's steps on a stiff loop: raise "
                 "max_steps or pass solver=soro_spt.stiff_solver())")
    nonfinite = "the state or the control became non-finite"
    solver_failed = "the ODE solver failed"


def _code(item) -> int:
    return int(np.asarray(item._value))


#: The integer codes of :class:`Status` (what ``Solution.status`` holds).
SUCCESS, MAX_STEPS, NONFINITE, SOLVER_FAILED = (
    _code(Status.success), _code(Status.max_steps), _code(Status.nonfinite),
    _code(Status.solver_failed))
#: code -> message, from :class:`Status`.
STATUS_MESSAGES = {c: Status[i] for c, i in (
    (SUCCESS, Status.success), (MAX_STEPS, Status.max_steps), (NONFINITE, Status.nonfinite),
    (SOLVER_FAILED, Status.solver_failed))}


class SimulationError(RuntimeError):
    """A closed-loop run failed (see the message for where and why)."""


class Solution(eqx.Module):
    r"""A closed-loop run sampled on the fast grid ``ts = k h_f`` (``n + 1`` samples).

    - ``ts`` ``(n+1,)``; ``q``, ``qd`` ``(n+1, 6N)``: the plant's state at the samples
      (the last entry is the final state).
    - ``u`` ``(n, 6N)``: the generalised force applied over each period (torque hold:
      the held value; otherwise the value re-formed at the period's start), after
      saturation.
    - ``records``: the controller's diagnostics at its ``n`` fast samples (what it
      computed there: at ``sample_times``, like ``u``), name -> ``(n,)``, e.g. SPT's
      ``V2``, ``V3``, ``Sigma``, ``eps``, PD's ``Sigma`` (the controller's
      ``diagnostics``: the solution itself knows no controller).
    - ``num_steps`` ``(n,)``: integrator steps (accepted + rejected) per period;
      ``num_slow_steps`` ``(n_slow,)`` for the decomposed plant's slow solves.
    - ``held``: the controller's held pytree at the end (pass it as ``held0`` to continue
      a run; it carries integrator states and the like).
    - ``status``: the integer code of a :class:`Status` item: ``SUCCESS`` (0),
      ``MAX_STEPS`` (1), ``NONFINITE`` (2) or ``SOLVER_FAILED`` (3) (:attr:`result`: the
      item, with its message); ``failure_time``/``failure_q``/``failure_qd``: start of the
      failing period and the last finite state there (``nan`` when none failed).
    """

    ts: jax.Array
    q: jax.Array
    qd: jax.Array
    u: jax.Array
    num_steps: jax.Array
    status: jax.Array
    failure_time: jax.Array
    failure_q: jax.Array
    failure_qd: jax.Array
    records: dict = eqx.field(default_factory=dict)
    num_slow_steps: jax.Array | None = None
    held: object = None

    @property
    def sample_times(self) -> jax.Array:
        """``(n,)``: the controller's fast sample instants ``ts[:-1]`` (of ``u`` and
        ``records``)."""
        return self.ts[..., :-1]

    @property
    def result(self) -> Status:
        """The :class:`Status` item of ``status`` (one run, or a batch: compare it with
        an item, ``sol.result == Status.nonfinite``; ``Status[sol.result]`` is the
        message of one run)."""
        # An item's one leaf is its code: the item of ``status`` is ``success``'s tree
        # with that leaf replaced.
        code = jnp.asarray(self.status, jnp.int32)
        return jax.tree.map(lambda _: code, Status.success)

    @property
    def ok(self) -> jax.Array:
        return self.status == SUCCESS

    @property
    def Sigma(self):
        """The controller's Lyapunov function at the samples (``records["Sigma"]``), if its
        diagnostics have one (every other diagnostic: ``records[name]``)."""
        return self.records.get("Sigma")

    @property
    def stats(self) -> dict:
        """Integrator statistics: total steps, periods, steps per period (mean, max)."""
        total = jnp.sum(self.num_steps, -1)
        out = dict(num_steps=total, num_periods=self.num_steps.shape[-1],
                   mean_steps_per_period=total / self.num_steps.shape[-1],
                   max_steps_per_period=jnp.max(self.num_steps, -1))
        if self.num_slow_steps is not None:
            out["num_slow_steps"] = jnp.sum(self.num_slow_steps, -1)
        return out


class Failure(eqx.Module):
    """The first failure of a run: status, period start time and last finite state."""

    status: jax.Array
    time: jax.Array
    q: jax.Array
    qd: jax.Array

    @classmethod
    def none(cls, q):
        nan = jnp.full_like(q, jnp.nan)
        return cls(jnp.asarray(SUCCESS), jnp.asarray(jnp.nan, q.dtype), nan, nan)

    def record(self, code, t, q, qd):
        new = (self.status == SUCCESS) & (code != SUCCESS)
        pick = lambda a, b: jnp.where(new, a, b)  # noqa: E731
        return Failure(pick(code, self.status), pick(t, self.time), pick(q, self.q),
                       pick(qd, self.qd))

    @property
    def failed(self):
        return self.status != SUCCESS


def raise_if_failed(sol: Solution, who: str = "simulation", detail: str = "") -> Solution:
    """Raise :class:`SimulationError` if ``sol`` (concrete; one run or a batch) failed.

    The message names the status, the start time of the failing period and the last
    finite state (one run) or the failing members (a batch); ``detail`` is appended to
    a step-budget message. Returns ``sol`` otherwise.
    """
    status = np.asarray(sol.status)
    if status.ndim == 0:
        code = int(status)
        if code != SUCCESS:
            extra = detail if code == MAX_STEPS else ""
            with np.printoptions(precision=4, threshold=60):
                raise SimulationError(
                    f"{who}: {STATUS_MESSAGES[code]}{extra} in the period starting at "
                    f"t = {float(sol.failure_time):.6g} s; last finite state there:\n"
                    f"  q  = {np.asarray(sol.failure_q)}\n  qd = {np.asarray(sol.failure_qd)}")
        return sol
    flat = status.reshape(-1)
    bad = np.flatnonzero(flat != SUCCESS)
    if bad.size:
        times = np.asarray(sol.failure_time).reshape(-1)[bad]
        raise SimulationError(
            f"{who}: batch members {bad.tolist()} failed (statuses {flat[bad].tolist()}: "
            f"{[STATUS_MESSAGES[int(c)] for c in flat[bad]]}; at t = {times.tolist()} s); "
            f"the others succeeded")
    return sol
