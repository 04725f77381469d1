r"""Closed-loop simulation (CONTROL.md, "Multi-rate execution" and "PD baseline").

**SPT, multi-rate** (:func:`simulate_spt`). Fast period ``h_f``, slow period
``h_s = m h_f``, realised as nested ``lax.scan``s:

- outer scan over slow periods: sample the full state, compute ``M, s``,
  ``eps``, the slow target ``qdd_s*``, the coupling prediction
  ``qdd_f^hold = qdd_f*`` and ``u_s = H_s qdd_s* - s_s + H_sf qdd_f^hold``; hold them;
- inner scan over the ``m`` fast periods: sample the state, recompute ``M, s``,
  ``eps``, ``qdd_f*`` and ``u_f = H_f qdd_f* - s_f + H_fs qdd_s^hold`` (slow
  quantities frozen), and advance the plant over ``h_f`` with diffrax ``Dopri5``
  (adaptive inside the period, PID step-size control).

What the sampler holds between samples (``hold=``):

- ``"acceleration"`` (default): the backstepping layer is sampled: its targets
  ``qdd_f*`` (fast rate) and ``qdd_s*`` (slow rate) are held, and the torque is
  re-formed from the model at the current state, ``u(t) = M(q) qdd^hold - s(q, qd)``
  block by block (each coupling term uses the other subsystem's held target). This
  is an inner inverse-dynamics loop under a two-rate outer loop; with an exact model
  the plant follows the held targets, ``qdd = [qdd_f^hold; qdd_s^hold]``.
- ``"torque"``: zero-order hold of the torques ``u_f`` (fast rate) and ``u_s`` (slow
  rate) themselves (CONTROL.md read literally). On the paper's arm this loop is
  unstable at ``h_f = 0.01 s``: the held cancellation of the viscous forces goes stale
  on time scales of ``1 / 660 s``, and an error in the held coupling force is
  amplified ~10^2-10^3 times in the light distal pieces (docs/controllers.md).

Two plants (``plant=``):

- ``"full"``: the true coupled PCS dynamics ``M qdd = s + u``;
- ``"decomposed"``: the paper's computational scheme. Over a slow period both
  subsystems start from the sampled state ``x_k`` (the two threads run
  concurrently): the fast states follow the fast block row
  ``H_f qdd_f = s_f + u_f - H_fs qdd_s^hold`` with the slow state frozen at ``x_k``
  (inner loop, fast periods); the slow states follow the slow block row
  ``H_s qdd_s = s_s + u_s - H_sf qdd_f^hold`` with the fast state frozen at ``x_k``
  (one coarse adaptive solve over ``h_s``). The coupling accelerations are the
  held predictions of the controller, so each subsystem sees exactly the model
  its law was designed on; what ``decomposed`` drops is the motion of the other
  subsystem inside the period.

``model=`` gives the controller its own arm (default: the plant itself), to study
model error.

**PD** (:func:`simulate_pd`): the full plant under :class:`~soro_spt.PDController`,
continuous control (``hold=False``, evaluated inside the right-hand side) or
held over each recording period ``dt`` (``hold=True``). The horizon is cut into
periods of ``dt``, one adaptive solve each (bounded memory and step budget).

**Transformations.** All of it is ``jit``-able, ``eqx.filter_vmap``-able over
batched controllers (gains are leaves; topology and time grid are static) and
differentiable in the gains: diffrax's default ``RecursiveCheckpointAdjoint``
inside each period (``max_steps`` per period bounds its memory) and
``jax.checkpoint`` around each slow period / PD period (the backward pass keeps one
state per period, so memory grows linearly and slowly with the horizon).

**Failures.** Every period is solved with ``throw=False``; the first failure
(exhausted step budget, non-finite state or control, other solver failure) is
recorded in :attr:`Solution.status` with its time and the last finite state,
and the run is frozen from there (later periods take zero steps), so one
diverging member of a batch does not poison the others. With ``throw=True``
(default) a failure raises :class:`SimulationError` naming the time and state
when called eagerly, or an ``eqx.error_if`` runtime error under a transformation.
"""

from __future__ import annotations

import dataclasses
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .arm import Arm, rest_strain
from .control import PDController, SPTController, check_reference
from .dynamics import mass_and_forces, mass_matrix, solve_mass
from .partition import blocks, merge, split

__all__ = [
    "Solution", "SimulationError", "simulate_spt", "simulate_pd", "raise_if_failed",
    "SUCCESS", "MAX_STEPS", "NONFINITE", "SOLVER_FAILED", "STATUS_MESSAGES",
]

SUCCESS, MAX_STEPS, NONFINITE, SOLVER_FAILED = 0, 1, 2, 3
STATUS_MESSAGES = {
    SUCCESS: "success",
    MAX_STEPS: "the integrator step budget (max_steps per period) was exhausted",
    NONFINITE: "the state or the control became non-finite",
    SOLVER_FAILED: "the ODE solver failed",
}


class SimulationError(RuntimeError):
    """A closed-loop run failed (see the message for where and why)."""


class Solution(eqx.Module):
    r"""A closed-loop run sampled on the fast grid ``ts = t0 + k h`` (``n + 1`` samples).

    - ``ts`` ``(n+1,)``; ``q``, ``qd`` ``(n+1, 6N)``: the sampled states (what the
      controller saw; the last entry is the final state).
    - ``u`` ``(n, 6N)``: the control held over each period (PD continuous: the
      control at the period's start).
    - ``V2``, ``V3``, ``Sigma`` ``(n+1,)``: the Lyapunov functions at the samples
      (PD: ``Sigma`` is the PD Lyapunov function, ``V2 = V3 = None``).
    - ``eps`` ``(n+1,)``: ``||M^p||_F / ||M^c||_F`` at the samples (SPT; PD: ``None``).
    - ``num_steps`` ``(n,)``: integrator steps (accepted + rejected) per period;
      ``num_slow_steps`` ``(n_slow,)`` for the decomposed plant's slow solves.
    - ``status``: ``SUCCESS`` (0), ``MAX_STEPS`` (1), ``NONFINITE`` (2) or
      ``SOLVER_FAILED`` (3); ``failure_time``/``failure_q``/``failure_qd``: start of the
      failing period and the last finite state there (``nan`` when none failed).
    """

    ts: jax.Array
    q: jax.Array
    qd: jax.Array
    u: jax.Array
    Sigma: jax.Array
    num_steps: jax.Array
    status: jax.Array
    failure_time: jax.Array
    failure_q: jax.Array
    failure_qd: jax.Array
    V2: jax.Array | None = None
    V3: jax.Array | None = None
    eps: jax.Array | None = None
    num_slow_steps: jax.Array | None = None

    @property
    def ok(self) -> jax.Array:
        return self.status == SUCCESS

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


# ---------------------------------------------------------------- configuration

def _positive_float(name, x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number (static), got {x!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    return v


def _integer_ratio(num_name, num, den_name, den):
    r = num / den
    k = round(r)
    if k < 1 or abs(r - k) > 1e-9 * max(1.0, r):
        raise ValueError(f"{num_name} = {num:g} must be a positive integer multiple of "
                         f"{den_name} = {den:g} (ratio {r:.6g})")
    return int(k)


@dataclasses.dataclass(frozen=True)
class _Config:
    """Static settings of one run (hashable: part of the compiled function's key)."""

    num_outer: int
    num_inner: int
    h: float
    plant: str
    rtol: float
    atol: float
    max_steps: int
    hold: str = "acceleration"


def _solver_settings(rtol, atol, max_steps):
    rtol, atol = _positive_float("rtol", rtol), _positive_float("atol", atol)
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer (per period), got {max_steps!r}")
    return rtol, atol, int(max_steps)


def _initial_state(arm, q0, qd0):
    q0 = rest_strain(arm) if q0 is None else jnp.asarray(q0, jnp.result_type(float))
    qd0 = jnp.zeros(arm.dof, q0.dtype) if qd0 is None else jnp.asarray(qd0, q0.dtype)
    for name, x in (("q0", q0), ("qd0", qd0)):
        if x.shape != (arm.dof,):
            raise ValueError(f"{name} must have shape ({arm.dof},) for a {arm.num_pieces}-piece "
                             f"arm, got shape {x.shape}")
    return q0, qd0


# ---------------------------------------------------------------- one period

def _plant(arm, model, q, qd):
    """``(M, s)`` of the plant and ``(M^, s^)`` of the controller's model at ``(q, qd)``."""
    plant = mass_and_forces(arm, q, qd)
    return plant, (plant if model is None else mass_and_forces(model, q, qd))


def _full_field(t, y, args):
    """Full plant under a held torque ``u``."""
    arm, u = args
    q, qd = y
    M, s = mass_and_forces(arm, q, qd)
    return qd, solve_mass(M, s + u)


def _composite_torque(controller, M, s, a_f, a_s):
    return merge(controller.partition, controller.fast_control(M, s, a_f, a_s),
                 controller.slow_control(M, s, a_s, a_f))


def _full_field_accel(t, y, args):
    """Full plant, held targets ``a_f, a_s``: the torque is re-formed at the current state."""
    arm, model, controller, a_f, a_s = args
    q, qd = y
    (M, s), (Mm, sm) = _plant(arm, model, q, qd)
    return qd, solve_mass(M, s + _composite_torque(controller, Mm, sm, a_f, a_s))


def _merged(partition, own, frozen, own_is_fast):
    (q_o, qd_o), (q_x, qd_x) = own, frozen
    if own_is_fast:
        return merge(partition, q_o, q_x), merge(partition, qd_o, qd_x)
    return merge(partition, q_x, q_o), merge(partition, qd_x, qd_o)


def _fast_field(t, y, args):
    """Decomposed plant, fast block row ``H_f qdd_f = s_f + u_f - H_fs qdd_s^hold``, slow frozen.

    ``law`` is ``(u_f, None)`` (held torque) or ``(None, a_f)`` (held target).
    """
    arm, model, controller, frozen, a_s_hold, law = args
    part = controller.partition
    (M, s), (Mm, sm) = _plant(arm, model, *_merged(part, y, frozen, True))
    u_f = law[0] if law[0] is not None else controller.fast_control(Mm, sm, law[1], a_s_hold)
    b = blocks(part, M)
    return y[1], solve_mass(b.H_f, split(part, s)[0] + u_f - b.H_fs @ a_s_hold)


def _slow_field(t, y, args):
    """Decomposed plant, slow block row ``H_s qdd_s = s_s + u_s - H_sf qdd_f^hold``, fast frozen."""
    arm, model, controller, frozen, a_f_hold, law = args
    part = controller.partition
    (M, s), (Mm, sm) = _plant(arm, model, *_merged(part, y, frozen, False))
    u_s = law[0] if law[0] is not None else controller.slow_control(Mm, sm, law[1], a_f_hold)
    b = blocks(part, M)
    return y[1], solve_mass(b.H_s, split(part, s)[1] + u_s - b.H_sf @ a_f_hold)


def _pd_field(t, y, args):
    arm, model, controller, reference = args
    q, qd = y
    u = controller.control(arm if model is None else model, q, qd, reference(t))
    M, s = mass_and_forces(arm, q, qd)
    return qd, solve_mass(M, s + u)


def _all_finite(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _advance(field, y, t0, h, args, dt0, frozen, cfg: _Config):
    """Solve ``y' = field`` over ``[t0, t0 + h]`` (zero length when ``frozen``).

    Returns ``(y1, steps, accepted, code)``; on failure ``y1`` is the input ``y``.
    """
    t1 = t0 + jnp.where(frozen, 0.0, h)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri5(), t0, t1, dt0, y, args,
        stepsize_controller=diffrax.PIDController(rtol=cfg.rtol, atol=cfg.atol),
        max_steps=cfg.max_steps, throw=False, saveat=diffrax.SaveAt(t1=True))
    y1 = jax.tree_util.tree_map(lambda x: x[-1], sol.ys)
    code = jnp.where(sol.result == diffrax.RESULTS.successful, SUCCESS,
                     jnp.where(sol.result == diffrax.RESULTS.max_steps_reached, MAX_STEPS,
                               SOLVER_FAILED))
    code = jnp.where((code == SUCCESS) & ~_all_finite(y1), NONFINITE, code)
    good = code == SUCCESS
    y1 = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), y1, y)
    steps = sol.stats["num_steps"]
    return y1, steps, sol.stats["num_accepted_steps"], code


def _next_dt(h, accepted, dt):
    """Initial step of the next period: the mean accepted step of this one."""
    return jnp.where(accepted > 0, h / jnp.maximum(accepted, 1), dt)


class _Failure(eqx.Module):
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
        return _Failure(pick(code, self.status), pick(t, self.time), pick(q, self.q),
                        pick(qd, self.qd))

    @property
    def failed(self):
        return self.status != SUCCESS


# ---------------------------------------------------------------- SPT

@eqx.filter_jit
def _spt_run(arm: Arm, model, controller: SPTController, reference, q0, qd0, cfg: _Config):
    part = controller.partition
    h = cfg.h
    hs = h * cfg.num_inner
    torque = cfg.hold == "torque"
    ctrl_arm = arm if model is None else model

    def fast_period(carry, j, k):
        y, hold, dt, fail = carry
        q, qd = y
        t = (k * cfg.num_inner + j) * h
        ref = reference(t)
        # One evaluation of the model per sample (and one compiled copy of it).
        M, s = mass_and_forces(ctrl_arm, q, qd)
        eps = controller.eps(M)
        a_f = controller.fast_acceleration(q, qd, ref, eps)
        # The slow sample is the first fast sample of the slow period: there the slow
        # law and the coupling prediction are computed and then held for m periods.
        a_s_new = controller.slow_acceleration(q, qd, ref)
        first = j == 0
        u_s, a_s, a_f_hold = (jnp.where(first, new, old) for new, old in zip(
            (controller.slow_control(M, s, a_s_new, a_f), a_s_new, a_f), hold))
        u_f = controller.fast_control(M, s, a_f, a_s)
        # Torque hold: u_s as sampled; target hold: u_s re-formed with the current a_f.
        u = merge(part, u_f, u_s if torque else controller.slow_control(M, s, a_s, a_f))
        V2, V3, Sigma = controller.lyapunov(M, q, qd, ref)
        fail = fail.record(jnp.where(jnp.all(jnp.isfinite(u)), SUCCESS, NONFINITE), t, q, qd)
        if cfg.plant == "full":
            field, args = ((_full_field, (arm, u)) if torque else
                           (_full_field_accel, (arm, model, controller, a_f, a_s)))
            y1, steps, acc, code = _advance(field, y, t, h, args, dt, fail.failed, cfg)
        else:
            (q_f, q_s), (qd_f, qd_s) = split(part, q), split(part, qd)
            law = (u_f, None) if torque else (None, a_f)
            (q_f, qd_f), steps, acc, code = _advance(
                _fast_field, (q_f, qd_f), t, h, (arm, model, controller, (q_s, qd_s), a_s, law),
                dt, fail.failed, cfg)
            y1 = (merge(part, q_f, q_s), merge(part, qd_f, qd_s))
        fail = fail.record(code, t, q, qd)
        out = dict(q=q, qd=qd, u=u, V2=V2, V3=V3, Sigma=Sigma, eps=eps, num_steps=steps)
        return (y1, (u_s, a_s, a_f_hold), _next_dt(h, acc, dt), fail), out

    def slow_period(carry, k):
        y, hold, dt, dt_slow, fail = carry
        (y1, hold, dt, fail), out = jax.lax.scan(
            lambda c, j: fast_period(c, j, k), (y, hold, dt, fail), jnp.arange(cfg.num_inner))
        if cfg.plant == "decomposed":
            u_s, a_s, a_f_hold = hold
            (q_f, q_s), (qd_f, qd_s) = split(part, y[0]), split(part, y[1])
            law = (u_s, None) if torque else (None, a_s)
            (q_s, qd_s), steps, acc, code = _advance(
                _slow_field, (q_s, qd_s), k * hs, hs,
                (arm, model, controller, (q_f, qd_f), a_f_hold, law), dt_slow, fail.failed, cfg)
            fail = fail.record(code, k * hs, *y)
            q_f1, qd_f1 = split(part, y1[0])[0], split(part, y1[1])[0]
            y1 = (merge(part, q_f1, q_s), merge(part, qd_f1, qd_s))
            dt_slow = _next_dt(hs, acc, dt_slow)
            out["num_slow_steps"] = steps
        return (y1, hold, dt, dt_slow, fail), out

    zero_s = jnp.zeros(part.slow_dof, q0.dtype)
    hold0 = (zero_s, zero_s, jnp.zeros(part.fast_dof, q0.dtype))  # replaced at the first sample
    carry0 = ((q0, qd0), hold0, jnp.asarray(h, q0.dtype), jnp.asarray(hs, q0.dtype),
              _Failure.none(q0))
    (yT, _, _, _, fail), out = jax.lax.scan(jax.checkpoint(slow_period), carry0,
                                            jnp.arange(cfg.num_outer))
    n = cfg.num_outer * cfg.num_inner
    flat = {key: v.reshape((n,) + v.shape[2:]) for key, v in out.items() if key != "num_slow_steps"}
    MT = mass_matrix(ctrl_arm, yT[0])  # the final sample's Lyapunov values and eps
    V2T, V3T, SigmaT = controller.lyapunov(MT, yT[0], yT[1], reference(n * h))
    last = dict(q=yT[0], qd=yT[1], V2=V2T, V3=V3T, Sigma=SigmaT, eps=controller.eps(MT))
    cat = {key: jnp.concatenate([flat[key], last[key][None]], 0) for key in last}
    return Solution(
        ts=h * jnp.arange(n + 1, dtype=q0.dtype), q=cat["q"], qd=cat["qd"], u=flat["u"],
        V2=cat["V2"], V3=cat["V3"], Sigma=cat["Sigma"], eps=cat["eps"],
        num_steps=flat["num_steps"], num_slow_steps=out.get("num_slow_steps"),
        status=fail.status, failure_time=fail.time, failure_q=fail.q, failure_qd=fail.qd)


def _raise_on_failure(sol: Solution, who: str, cfg: _Config):
    if isinstance(sol.status, jax.core.Tracer):
        # Under a transformation only a static message is possible.
        return eqx.error_if(sol, sol.status != SUCCESS,
                            f"{who}: the closed loop failed (exhausted step budget or non-finite "
                            f"state); rerun with throw=False and read Solution.status, "
                            f"failure_time, failure_q, failure_qd")
    extra = f" (max_steps = {cfg.max_steps} per period of {cfg.h:g} s)"
    return raise_if_failed(sol, who, extra)


def raise_if_failed(sol: Solution, who: str = "simulation", _extra: str = "") -> Solution:
    """Raise :class:`SimulationError` if ``sol`` (concrete; one run or a batch) failed.

    The message names the status, the start time of the failing period and the last
    finite state (one run) or the failing members (a batch). Returns ``sol`` otherwise.
    """
    status = np.asarray(sol.status)
    if status.ndim == 0:
        code = int(status)
        if code != SUCCESS:
            extra = _extra if code == MAX_STEPS else ""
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


def _check_model(arm, model):
    if model is not None and (not isinstance(model, Arm) or model.num_pieces != arm.num_pieces
                              or model.quadrature_points != arm.quadrature_points):
        raise ValueError(f"model must be an Arm with the plant's {arm.num_pieces} pieces and "
                         f"{arm.quadrature_points} quadrature points, got {model!r}")


def simulate_spt(arm: Arm, controller: SPTController, reference, *, t1: float,
                 h_fast: float = 0.01, slow_every: int | None = None,
                 h_slow: float | None = None, plant: str = "full", rtol: float = 1e-6,
                 atol: float = 1e-8, max_steps: int = 4096, hold: str = "acceleration",
                 throw: bool = True, q0=None, qd0=None, model: Arm | None = None) -> Solution:
    r"""Run the multi-rate SPT closed loop from ``t = 0`` to ``t1``.

    **Arguments:**

    - ``arm``, ``controller`` (:class:`~soro_spt.SPTController`), ``reference``
      (``t -> (q^d, qd^d, qdd^d)``, e.g. :class:`~soro_spt.SetPoint`).
    - ``t1``: horizon (s), a multiple of ``h_slow``. Static.
    - ``h_fast``: fast period ``h_f`` (s). ``slow_every``: ``m`` (integer, default 10)
      or ``h_slow = m h_f`` (must be an integer multiple of ``h_fast``). Static.
    - ``plant``: ``"full"`` or ``"decomposed"`` (module docstring).
    - ``hold``: what the sampler holds (module docstring): ``"acceleration"``
      (default: the backstepping targets, torque re-formed at the current state) or
      ``"torque"`` (zero-order hold of ``u`` itself).
    - ``rtol``, ``atol``: Dopri5 tolerances; ``max_steps``: step budget per period
      (and the size of diffrax's checkpointing for gradients).
    - ``throw``: raise on failure (see the module docstring) or only record
      ``Solution.status``.
    - ``q0``, ``qd0``: initial state, default the straight rod at rest.
    - ``model``: the controller's arm (default ``arm``: exact model).

    **Returns:** a :class:`Solution` on the fast grid.
    """
    if not isinstance(controller, SPTController):
        raise ValueError(f"simulate_spt needs an SPTController, got {type(controller).__name__}")
    controller.partition.check_arm(arm)
    check_reference(arm, reference)
    h = _positive_float("h_fast", h_fast)
    if h_slow is not None:
        m = _integer_ratio("h_slow", _positive_float("h_slow", h_slow), "h_fast", h)
        if slow_every is not None and slow_every != m:
            raise ValueError(f"slow_every = {slow_every!r} contradicts h_slow / h_fast = {m}")
    else:
        m = 10 if slow_every is None else slow_every
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ValueError(f"slow_every must be a positive integer (h_slow = slow_every * "
                             f"h_fast), got {slow_every!r}")
    n_outer = _integer_ratio("t1", _positive_float("t1", t1), "h_slow", h * m)
    if plant not in ("full", "decomposed"):
        raise ValueError(f"plant must be 'full' or 'decomposed', got {plant!r}")
    if hold not in ("acceleration", "torque"):
        raise ValueError(f"hold must be 'acceleration' or 'torque', got {hold!r}")
    rtol, atol, max_steps = _solver_settings(rtol, atol, max_steps)
    q0, qd0 = _initial_state(arm, q0, qd0)
    cfg = _Config(num_outer=n_outer, num_inner=int(m), h=h, plant=plant, rtol=rtol, atol=atol,
                  max_steps=max_steps, hold=hold)
    _check_model(arm, model)
    sol = _spt_run(arm, model, controller, reference, q0, qd0, cfg)
    return _raise_on_failure(sol, "simulate_spt", cfg) if throw else sol


# ---------------------------------------------------------------- PD

@eqx.filter_jit
def _pd_run(arm: Arm, model, controller: PDController, reference, q0, qd0, cfg: _Config):
    h = cfg.h
    ctrl_arm = arm if model is None else model

    def period(carry, k):
        y, dt, fail = carry
        q, qd = y
        t = k * h
        ref = reference(t)
        u = controller.control(ctrl_arm, q, qd, ref)
        M, _ = mass_and_forces(arm, q, qd)
        V = controller.lyapunov(arm, M, q, qd, ref)
        fail = fail.record(jnp.where(jnp.all(jnp.isfinite(u)), SUCCESS, NONFINITE), t, q, qd)
        if cfg.hold == "torque":
            y1, steps, acc, code = _advance(_full_field, y, t, h, (arm, u), dt, fail.failed, cfg)
        else:
            y1, steps, acc, code = _advance(_pd_field, y, t, h, (arm, model, controller, reference),
                                            dt, fail.failed, cfg)
        fail = fail.record(code, t, q, qd)
        return (y1, _next_dt(h, acc, dt), fail), dict(q=q, qd=qd, u=u, Sigma=V, num_steps=steps)

    carry0 = ((q0, qd0), jnp.asarray(h, q0.dtype), _Failure.none(q0))
    (yT, _, fail), out = jax.lax.scan(jax.checkpoint(period), carry0, jnp.arange(cfg.num_outer))
    n = cfg.num_outer
    MT, _ = mass_and_forces(arm, *yT)
    VT = controller.lyapunov(arm, MT, yT[0], yT[1], reference(n * h))
    cat = lambda a, b: jnp.concatenate([a, b[None]], 0)  # noqa: E731
    return Solution(
        ts=h * jnp.arange(n + 1, dtype=q0.dtype), q=cat(out["q"], yT[0]),
        qd=cat(out["qd"], yT[1]), u=out["u"], Sigma=cat(out["Sigma"], VT),
        num_steps=out["num_steps"], status=fail.status, failure_time=fail.time,
        failure_q=fail.q, failure_qd=fail.qd)


def simulate_pd(arm: Arm, controller: PDController, reference, *, t1: float, dt: float = 0.01,
                hold: bool = False, rtol: float = 1e-6, atol: float = 1e-8,
                max_steps: int = 4096, throw: bool = True, q0=None, qd0=None,
                model: Arm | None = None) -> Solution:
    r"""Run the PD baseline on the full plant from ``t = 0`` to ``t1``.

    ``dt`` is the recording period (and the hold period when ``hold=True``);
    ``t1`` must be a multiple of it. Other arguments as :func:`simulate_spt`.
    ``Solution.Sigma`` is the PD Lyapunov function ``1/2 e_dot^T M e_dot + 1/2 e^T (Kp + K) e``.
    """
    if not isinstance(controller, PDController):
        raise ValueError(f"simulate_pd needs a PDController, got {type(controller).__name__}")
    controller.check_arm(arm)
    check_reference(arm, reference)
    h = _positive_float("dt", dt)
    n = _integer_ratio("t1", _positive_float("t1", t1), "dt", h)
    rtol, atol, max_steps = _solver_settings(rtol, atol, max_steps)
    q0, qd0 = _initial_state(arm, q0, qd0)
    cfg = _Config(num_outer=n, num_inner=1, h=h, plant="full", rtol=rtol, atol=atol,
                  max_steps=max_steps, hold="torque" if hold else "continuous")
    _check_model(arm, model)
    sol = _pd_run(arm, model, controller, reference, q0, qd0, cfg)
    return _raise_on_failure(sol, "simulate_pd", cfg) if throw else sol
