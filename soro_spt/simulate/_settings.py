r"""The static configuration of a closed-loop run and its checks (before anything compiles)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import Arm, as_float_array, concrete, rest_strain
from ._stiff import Unsplit, ViscoelasticSplit, as_integrator

__all__ = ["Settings", "Noise", "settings", "initial_state", "check_model", "check_u_max",
           "check_drive",
           "PLANTS", "HOLDS", "DIFFERENTIATION"]

PLANTS = ("full", "decomposed")
HOLDS = ("acceleration", "torque")
#: How a run is differentiated: ``"reverse"`` (``jax.grad``, ``jax.vjp``: diffrax's
#: checkpointed adjoint), ``"forward"`` (``jax.jvp``, ``jax.jacfwd``: diffrax's
#: forward mode; no reverse pass to compile, for a few parameters), or ``None`` (not
#: at all: the steps of an explicit solver are not capped for its derivatives, and
#: differentiating the run raises).
DIFFERENTIATION = ("reverse", "forward", None)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Static settings of one run (hashable: part of the compiled function's key).

    ``num_slow`` slow periods of ``slow_every`` fast periods; the plant, the hold, the
    solver and its tolerances; the measurement delay in fast periods. The fast period
    itself is not here: it is a traced argument of the run, so runs that differ only in
    ``h_fast`` (a sampling-rate map) share one compiled program.
    """

    num_slow: int
    slow_every: int
    plant: str
    hold: str
    solver: Unsplit | ViscoelasticSplit
    rtol: float
    atol: float
    max_steps: int
    delay: int = 0
    differentiation: str | None = None

    @property
    def num_fast(self) -> int:
        return self.num_slow * self.slow_every

    @property
    def stability_cap(self):
        """The step cap of a differentiated run (``None``: not differentiated, or a solver
        without one): :mod:`soro_spt.simulate._stability`."""
        return None if self.differentiation is None else self.solver.stability_cap()


class Noise(eqx.Module):
    """Seeded Gaussian measurement noise on the sampled ``q`` and ``qd``.

    ``key``: a ``jax.random`` key (``jax.random.key(seed)`` or ``PRNGKey(seed)``); a
    leaf, so a batch of runs can be vmapped over keys. ``q_std``, ``qd_std``: standard
    deviations (scalar or ``(6N,)``), in the units of the strains and strain rates.
    Sample ``k`` uses ``fold_in(key, k)``: the noise is reproducible and independent
    of the chunking of a sweep.
    """

    key: jax.Array
    q_std: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    qd_std: jax.Array = eqx.field(converter=as_float_array, default=0.0)

    def __check_init__(self):
        key = self.key
        typed = isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
        raw = (isinstance(key, (jax.Array, np.ndarray)) and key.dtype == np.uint32
               and key.shape[-1:] == (2,))
        if not (typed or raw):
            raise TypeError(f"Noise.key must be a jax.random key (jax.random.key(seed) or "
                            f"jax.random.PRNGKey(seed)), got {type(key).__name__} "
                            f"{getattr(key, 'dtype', '')}")
        for name in ("q_std", "qd_std"):
            v = concrete(getattr(self, name))
            if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0)):
                raise ValueError(f"Noise.{name} must be finite and >= 0, got {v.tolist()}")

    def sample(self, k, q, qd):
        """``(q + n_q, qd + n_qd)`` at sample index ``k``."""
        key = self.key
        if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
            key = jax.random.wrap_key_data(key)
        kq, kqd = jax.random.split(jax.random.fold_in(key, k))
        return (q + self.q_std * jax.random.normal(kq, q.shape, q.dtype),
                qd + self.qd_std * jax.random.normal(kqd, qd.shape, qd.dtype))


def _positive_float(name, x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number (static), got {x!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {x!r}")
    return v


def _integer_ratio(num_name, num, den_name, den, minimum=1):
    r = num / den
    k = round(r)
    if k < minimum or abs(r - k) > 1e-9 * max(1.0, r):
        what = "a positive" if minimum >= 1 else "a non-negative"
        raise ValueError(f"{num_name} = {num:g} must be {what} integer multiple of "
                         f"{den_name} = {den:g} (ratio {r:.6g})")
    return int(k)


def _positive_int(name, x):
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 1:
        raise ValueError(f"{name} must be a positive integer, got {x!r}")
    return int(x)


def settings(*, t1, h_fast, slow_every, h_slow, plant, hold, solver, rtol, atol, max_steps,
             delay, differentiation=None) -> Settings:
    """Check the static arguments of :func:`soro_spt.simulate` and build :class:`Settings`."""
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
    n_slow = _integer_ratio("t1", _positive_float("t1", t1), "h_slow", h * m)
    if plant not in PLANTS:
        raise ValueError(f"plant must be 'full' or 'decomposed', got {plant!r}")
    if hold not in HOLDS:
        raise ValueError(f"hold must be 'acceleration' or 'torque', got {hold!r}")
    if differentiation not in DIFFERENTIATION:
        raise ValueError(f"differentiation must be 'reverse' (jax.grad), 'forward' "
                         f"(jax.jvp, jax.jacfwd) or None (not differentiated), got "
                         f"{differentiation!r}")
    solver = as_integrator(solver, plant)
    rtol, atol = _positive_float("rtol", rtol), _positive_float("atol", atol)
    max_steps = _positive_int("max_steps", max_steps)
    try:
        d = float(delay)
    except (TypeError, ValueError):
        raise ValueError(f"delay must be a number of seconds, got {delay!r}") from None
    if not math.isfinite(d) or d < 0:
        raise ValueError(f"delay must be >= 0 s, got {delay!r}")
    delay_periods = 0 if d == 0 else _integer_ratio("delay", d, "h_fast", h, minimum=0)
    return Settings(num_slow=n_slow, slow_every=int(m), plant=plant, hold=hold,
                    solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
                    delay=delay_periods, differentiation=differentiation)


def initial_state(arm: Arm, q0, qd0):
    q0 = rest_strain(arm) if q0 is None else jnp.asarray(q0, jnp.result_type(float))
    qd0 = jnp.zeros(arm.dof, q0.dtype) if qd0 is None else jnp.asarray(qd0, q0.dtype)
    for name, x in (("q0", q0), ("qd0", qd0)):
        if x.shape != (arm.dof,):
            raise ValueError(f"{name} must have shape ({arm.dof},) for a {arm.num_pieces}-piece "
                             f"arm, got shape {x.shape}")
    return q0, qd0


def check_model(arm: Arm, model) -> None:
    if model is not None and (not isinstance(model, Arm) or model.num_pieces != arm.num_pieces
                              or model.quadrature_points != arm.quadrature_points):
        raise ValueError(f"model must be an Arm with the plant's {arm.num_pieces} pieces and "
                         f"{arm.quadrature_points} quadrature points, got {model!r}")


def check_u_max(arm: Arm, u_max):
    """``u_max`` (a scalar or ``(6N,)``, > 0) as a ``(6N,)`` array, or ``None`` (a scalar
    and a vector cap run the same compiled program)."""
    if u_max is None:
        return None
    u = as_float_array(u_max)
    if u.shape not in ((), (arm.dof,)):
        raise ValueError(f"u_max must be a scalar or have shape ({arm.dof},), got shape {u.shape}")
    v = concrete(u)
    if v is not None and (np.any(np.isnan(v)) or np.any(v <= 0)):
        raise ValueError(f"u_max must be > 0 (per generalised force), got {v.tolist()}")
    return jnp.broadcast_to(u, (arm.dof,))


def check_drive(arm: Arm, controller, cfg: Settings, u_max, actuation, model_actuation):
    """``(drive, model_actuation)`` for a run (:mod:`soro_spt.simulate._drive`): what the
    controller's command drives. ``ValueError`` where the controller, the hold and the
    actuators do not fit together."""
    from ..actuation import Actuation
    from ._drive import ActuatorDrive, ForceDrive

    commands = getattr(controller, "commands", "force")
    name = type(controller).__name__
    if actuation is None:
        if model_actuation is not None:
            raise ValueError("model_actuation needs actuation (the plant's actuators), got "
                             "model_actuation only")
        if commands == "efforts":
            raise ValueError(f"{name} commands actuator efforts: pass actuation= (a "
                             f"soro_spt.actuation.Actuation, e.g. from tendon_arm())")
        return ForceDrive(check_u_max(arm, u_max)), None
    if not isinstance(actuation, Actuation):
        raise ValueError(f"actuation must be a soro_spt.actuation.Actuation or None, got "
                         f"{type(actuation).__name__}")
    actuation.check(arm)
    if commands != "efforts":
        raise ValueError(f"{name} commands a generalised force on every strain (full "
                         f"actuation), which the actuation's {actuation.size} efforts cannot "
                         f"produce: wrap it, Allocated({name}(...)), to map its command to "
                         f"efforts, or use an actuator law (ActuatorPID, EnergyShaping)")
    if cfg.hold != "torque":
        raise ValueError(f"actuation needs hold='torque' (the efforts are written at each fast "
                         f"sample and held), got hold={cfg.hold!r}")
    if u_max is not None:
        raise ValueError("u_max does not apply with an actuation: the efforts are bounded by "
                         "Actuation(lower=, upper=)")
    if model_actuation is None:
        model_actuation = actuation
    elif not isinstance(model_actuation, Actuation) or model_actuation.size != actuation.size:
        got = (f"{model_actuation.size} efforts" if isinstance(model_actuation, Actuation)
               else type(model_actuation).__name__)
        raise ValueError(f"model_actuation must be an Actuation with the plant's "
                         f"{actuation.size} efforts, got {got}")
    model_actuation.check(arm)
    controller.check_actuation(model_actuation)
    return ActuatorDrive(actuation), model_actuation
