"""Regulation with few bounded actuators, measured: targets the actuators can reach,
the controllers that drive them, one batch of runs and its numbers, the model box.

What ``experiments/tendon_arm.py`` computes: targets are equilibria of seeded random
admissible efforts (:func:`reachable_targets`) and tips of other such equilibria
reached back through :func:`~soro_spt.actuation.efforts_for_tip`
(:func:`tip_targets`), or given efforts or a given tip (:func:`actuated_targets`);
:func:`actuated_controllers` designs the laws on the controller's model;
:func:`actuated_batch` runs one controller to every target at once (``vmap``; one
compiled program per controller and arm) and returns, per target, the numbers of
:func:`actuated_metrics`; :func:`workspace_tips`: the tips the efforts reach.
"""

from __future__ import annotations

import contextlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import measures
from ..actuation import Actuation, efforts_for_tip, typical_efforts
from ..control import (ActuatorLQR, ActuatorPID, Allocated, Controller, EnergyShaping,
                       SetPoint, registry)
from ..kinematics import backbone, tip_pose
from ..statics import equilibrium
from ..simulate import simulate
from .metrics import SETTLING_BAND, SETTLING_MIN_DWELL, settling_time
from .model_error import ERROR_PARAMETERS, model_arm

__all__ = ["ACTUATED_BOX", "ACTUATED_PARAMETERS", "TIP_REACHED", "scaled_offsets",
           "random_efforts", "reachable_targets", "tip_targets", "actuated_targets",
           "workspace_tips", "actuated_metrics", "actuated_batch", "actuated_model",
           "actuator_controllers", "actuated_controllers", "TIP_LIMIT", "target_reached"]

#: The model-error box of the actuated experiments (half-widths, relative): the arm's
#: parameters as :data:`~soro_spt.analysis.ERROR_PARAMETERS`, and the actuators' offsets.
ACTUATED_BOX = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1, offset_scale=0.1)
ACTUATED_PARAMETERS = ERROR_PARAMETERS + ("offset_scale",)
#: A tip counts as reached by inverse statics when its equilibrium's tip is this close (m).
TIP_REACHED = 1e-6
#: A run reaches its target with status 0, settled, and its tip this close at the end (m).
TIP_LIMIT = 1e-3


def target_reached(row, tip_limit: float = TIP_LIMIT) -> bool:
    """Whether a run's row (:func:`actuated_batch`'s numbers of one target, as Python
    values) reached its target: status 0, settled, tip error <= ``tip_limit`` m."""
    return (row["status"] == 0 and row["tip_error"] is not None
            and row["tip_error"] <= tip_limit and row["settling_time"] is not None)


def scaled_offsets(actuation: Actuation, scale) -> Actuation:
    """``actuation`` with every routing offset times ``scale`` (traceable)."""
    return eqx.tree_at(lambda a: [act.offset for act in a.actuators], actuation,
                       [act.offset * scale for act in actuation.actuators])


def actuated_model(pieces: int, actuation: Actuation, errors) -> tuple:
    """``(arm, actuation)`` of a model with relative errors: the arm's as
    :func:`~soro_spt.analysis.model_arm`, ``offset_scale`` on the offsets (``1 + d``)."""
    unknown = sorted(set(errors) - set(ACTUATED_PARAMETERS))
    if unknown:
        raise ValueError(f"actuated_model: errors names unknown parameters {unknown}; expected "
                         f"some of {list(ACTUATED_PARAMETERS)}")
    arm_errors = {k: v for k, v in errors.items() if k != "offset_scale"}
    return (model_arm(pieces, arm_errors),
            scaled_offsets(actuation, 1.0 + errors.get("offset_scale", 0.0)))


def random_efforts(actuation: Actuation, count: int, *, seed: int, scale) -> np.ndarray:
    """``(count, m)`` efforts uniform in ``[lower, min(upper, lower + scale)]`` (seeded)."""
    if not isinstance(count, int) or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    rng = np.random.default_rng(seed)
    lo = np.asarray(actuation.lower, float)
    hi = np.minimum(np.asarray(actuation.upper, float), lo + np.broadcast_to(scale, lo.shape))
    return lo + (hi - lo) * rng.uniform(size=(count, actuation.size))


@eqx.filter_jit
def _equilibria(arm, actuation, efforts):
    def one(a):
        return equilibrium(arm, actuation=actuation, efforts=a, throw=False)
    return jax.vmap(one)(efforts)


def reachable_targets(arm, actuation: Actuation, efforts) -> np.ndarray:
    """The equilibria ``(count, 6N)`` of the rows of ``efforts`` (one compiled batch);
    ``ValueError`` naming the rows whose equilibrium did not converge."""
    q = np.asarray(_equilibria(arm, actuation, jnp.asarray(efforts)))
    bad = np.flatnonzero(~np.all(np.isfinite(q), 1))
    if bad.size:
        raise ValueError(f"efforts rows {bad.tolist()} have no converged equilibrium")
    return q


def tip_targets(arm, actuation: Actuation, count: int, *, seed: int, scale, tol=1e-9):
    """``count`` tips of equilibria of random admissible efforts, each reached back by
    :func:`~soro_spt.actuation.efforts_for_tip` from the middle of the bounds: a list of
    :class:`~soro_spt.actuation.TipEfforts` (its ``tip_error`` says how close)."""
    tips = [np.asarray(tip_pose(arm, q)[:3, 3])
            for q in reachable_targets(arm, actuation, random_efforts(actuation, count,
                                                                      seed=seed, scale=scale))]
    return tips, [efforts_for_tip(arm, actuation, p, tol=tol) for p in tips]


def _effort_scale(arm, actuation) -> np.ndarray:
    """The span of the random efforts: 1.1 times the typical efforts."""
    return 1.1 * np.asarray(typical_efforts(arm, actuation))


def actuated_targets(arm, actuation: Actuation, *, efforts=None, tip=None, count: int = 0,
                     tip_count: int = 0, seed: int = 0, labels=None, progress=None):
    """The targets of an actuated experiment: ``(names, q (k, 6N), skipped)``.

    Given ``efforts`` (m,) or a ``tip`` (3,) (m, base frame; reached back by
    :func:`~soro_spt.actuation.efforts_for_tip`), or both: those targets only, named
    ``"efforts"`` and ``"tip"``; a tip missed by more than :data:`TIP_REACHED` is a
    ``ValueError`` naming the argument and the miss. Otherwise ``count`` equilibria of
    seeded random admissible efforts (``"efforts k"``; :func:`random_efforts`, spread
    1.1 typical efforts) and ``tip_count`` tips of others (``"tip k"``;
    :func:`tip_targets`, seed ``seed + 1``); the tips inverse statics misses are left
    out, ``skipped``: their ``(k, miss)``. ``labels``: how errors name the arguments
    (e.g. a program's options; default their names); ``progress``: a context manager
    factory, ``progress(what)`` around the tip targets' inverse statics.
    """
    labels = {**{k: k for k in ("efforts", "tip", "count", "tip_count")}, **(labels or {})}
    names, qs, skipped = [], [], []
    if efforts is not None:
        a = actuation.check_efforts(np.asarray(efforts), labels["efforts"])
        qs.append(reachable_targets(arm, actuation, np.asarray(a)[None])[0])
        names.append("efforts")
    if tip is not None:
        found = efforts_for_tip(arm, actuation, np.asarray(tip))
        if found.tip_error > TIP_REACHED:
            raise ValueError(f"{labels['tip']} {[float(v) for v in tip]} is out of reach of the "
                             f"admissible efforts: the closest tip found is "
                             f"{found.tip_error:.3g} m away")
        qs.append(np.asarray(found.q))
        names.append("tip")
    if efforts is None and tip is None:
        scale = _effort_scale(arm, actuation)
        if count:
            qs.extend(reachable_targets(arm, actuation, random_efforts(
                actuation, count, seed=seed, scale=scale)))
            names += [f"efforts {k}" for k in range(count)]
        if tip_count:
            with (progress or (lambda what: contextlib.nullcontext()))(
                    f"inverse statics for {tip_count} tip targets"):
                _, found = tip_targets(arm, actuation, tip_count, seed=seed + 1, scale=scale)
            for k, f in enumerate(found):
                if f.tip_error > TIP_REACHED:
                    skipped.append((k, float(f.tip_error)))
                    continue
                qs.append(np.asarray(f.q))
                names.append(f"tip {k}")
    if not qs:
        raise ValueError(f"no targets: give {labels['efforts']} or {labels['tip']}, or "
                         f"{labels['count']} or {labels['tip_count']} >= 1 (tip targets "
                         f"that inverse statics misses are skipped)")
    return names, np.stack(qs), skipped


def workspace_tips(arm, actuation: Actuation, targets, *, count: int = 200, seed: int = 0):
    """What the efforts reach: ``(tips (count, 3), rest (points, 3), target_tips (k, 3))``,
    the tips of the equilibria of ``count`` seeded random admissible efforts (as
    :func:`actuated_targets`'), the unactuated arm's backbone and the tips of ``targets``
    (``(k, 6N)``), base frame."""
    qs = reachable_targets(arm, actuation, random_efforts(
        actuation, count, seed=seed, scale=_effort_scale(arm, actuation)))
    tip = jax.jit(jax.vmap(lambda q: tip_pose(arm, q)[:3, 3]))
    rest = np.asarray(backbone(arm, equilibrium(arm)))
    return np.asarray(tip(qs)), rest, np.asarray(tip(targets))


def actuated_metrics(sol, arm, actuation, target_q, band: float = SETTLING_BAND,
                     min_dwell: float = SETTLING_MIN_DWELL, floor=0.0) -> dict:
    """The numbers of one actuated run (pure JAX, for inside a batch): ``status``,
    ``final_error`` (max strain error at the end), ``tip_error`` (m, the tip's distance
    to the target's at the end), ``settling_time`` (the experiments' rule,
    :func:`~soro_spt.analysis.settling_time`, ``floor`` its noise floor),
    ``peak_effort``, ``min_effort`` (over the written efforts), ``saturated_fraction``
    (the share of samples at which the bounds clipped some effort), ``peak_clip``."""
    ref = SetPoint(target_q)
    tip = tip_pose(arm, sol.q[-1])[:3, 3]
    tip_t = tip_pose(arm, target_q)[:3, 3]
    failed = sol.status != 0
    clipped = sol.records["clipped_efforts"]
    return dict(status=sol.status,
                final_error=measures.final_error(sol, ref),
                tip_error=jnp.where(failed, jnp.nan, jnp.sqrt(jnp.sum((tip - tip_t) ** 2))),
                settling_time=settling_time(sol, ref, band, min_dwell, floor),
                peak_effort=jnp.max(sol.u), min_effort=jnp.min(sol.u),
                saturated_fraction=jnp.mean(clipped > 0),
                peak_clip=jnp.max(sol.records["clip"]))


def actuated_batch(arm, actuation, controller, targets, *, t1: float, h_fast: float,
                   slow_every: int, q0=None, model=None, model_actuation=None, noise=None,
                   delay: float = 0.0, max_steps: int = 4096, solver=None, floor=0.0):
    """Run ``controller`` from ``q0`` (default the unactuated equilibrium) to every row
    of ``targets`` (``(count, 6N)``) on the plant ``(arm, actuation)``, the controller's
    model ``(model, model_actuation)``; returns a dict of ``(count,)`` arrays
    (:func:`actuated_metrics`), the runs' strains ``q`` ``(count, n + 1, 6N)`` and efforts
    ``u`` ``(count, n, m)``. ``floor``: the settling rule's noise floor (strain), with
    ``noise``.

    ``controller``: a :class:`~soro_spt.control.Controller`; a function of the target
    ``q_t`` (6N,) returning one (a law designed at its target inside the batch, traced:
    e.g. the robust regulator's shaping); or a sequence of controllers, one per target
    (designed outside, e.g. :meth:`~soro_spt.control.ActuatorLQR.design`), stacked."""
    if q0 is None:
        q0 = equilibrium(arm)
    per_target = isinstance(controller, (list, tuple))
    if per_target:
        if len(controller) != len(targets):
            raise ValueError(f"controller: one per target expected ({len(targets)}), got "
                             f"{len(controller)}")
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *controller)
    make = None if isinstance(controller, Controller) or per_target else controller
    fixed = controller if isinstance(controller, Controller) else None
    out, (q, u) = _batch(arm, actuation, fixed, make, stacked if per_target else None,
                         jnp.asarray(targets), q0, model, model_actuation, noise,
                         jnp.asarray(float(floor)),
                         dict(t1=t1, h_fast=h_fast, slow_every=slow_every, delay=delay,
                              max_steps=max_steps, solver=solver))
    return {k: np.asarray(v) for k, v in out.items()}, np.asarray(q), np.asarray(u)


@eqx.filter_jit
def _batch(arm, actuation, fixed, make, stacked, targets, q0, model, model_actuation, noise,
           floor, settings):
    """One compiled program per arm, controller structure and settings (module level, so
    that the model-error members of a box, which differ in leaf values only, share it)."""
    def one(q_t, ctrl):
        ctrl = fixed if fixed is not None else (make(q_t) if ctrl is None else ctrl)
        sol = simulate(arm, ctrl, SetPoint(q_t), hold="torque", actuation=actuation, model=model,
                       model_actuation=model_actuation, noise=noise, q0=q0, throw=False,
                       **settings)
        return actuated_metrics(sol, arm, actuation, q_t, floor=floor), (sol.q, sol.u)
    return jax.vmap(one)(targets, stacked)


def actuator_controllers(arm, actuation, *, full_force=None) -> dict:
    """The actuated experiments' controllers by name, with their default gains:
    ``pid`` (:class:`~soro_spt.control.ActuatorPID`), ``energy``
    (:class:`~soro_spt.control.EnergyShaping`) and, for every ``name: controller`` in
    ``full_force`` (full-force laws), ``name`` allocated (:class:`~soro_spt.control.Allocated`).

    The actuator gains scale with the arm: ``Kp`` is the stiffness in the tendon's length
    of the arm's own bending over its length (``E J / (L |d|^2)``), ``Kd = 0.1 s Kp``,
    ``Ki = 0.5 /s Kp`` (docs/actuation.md).
    """
    d = jnp.stack([jnp.mean(jnp.sqrt(jnp.sum(a.offset.reshape(-1, 2) ** 2, -1)))
                   for a in actuation.actuators])
    c = jnp.abs(jnp.stack([a.scale() for a in actuation.actuators]))
    kp = np.asarray(arm.young * arm.second_moment / (arm.length * d * d * c))
    out = dict(pid=ActuatorPID(kp=kp, kd=0.1 * kp, ki=0.5 * kp),
               energy=EnergyShaping(kp=kp, kd=0.1 * kp))
    for name, ctrl in (full_force or {}).items():
        out[name] = Allocated(ctrl)
    return out


def actuated_controllers(arm, actuation, names, targets, *, partition=None, h_fast: float,
                         rho: float = 0.01, defaults=None, model=None,
                         model_actuation=None) -> dict:
    """``name -> controller`` as :func:`actuated_batch` takes it, designed on the
    controller's model ``(model, model_actuation)`` (``None``: the plant's):

    - ``lqr``: one :meth:`~soro_spt.control.ActuatorLQR.design` per row of ``targets``
      (efforts held ``h_fast`` s, ``rho`` their weight);
    - ``pid``, ``energy``: :func:`actuator_controllers`' laws;
    - a name of :mod:`~soro_spt.control.registry` (``defaults``: its gains, as
      :func:`~soro_spt.control.registry.make`'s), on ``partition``, allocated
      (:class:`~soro_spt.control.Allocated`); a law that designs on a model (the robust
      regulator): a function of the target, the law designed there on ``model``.
    """
    design_arm = arm if model is None else model
    own = actuator_controllers(arm, actuation)
    out = {}
    for name in names:
        if name == "lqr":
            out[name] = [ActuatorLQR.design(design_arm, model_actuation or actuation, q_t,
                                            h_fast, rho=rho) for q_t in targets]
            continue
        if name in own:
            out[name] = own[name]
            continue
        entry = registry.entry(name)  # ValueError naming the laws for an unknown name
        if partition is None:
            raise ValueError(f"actuated_controllers: the {name} controller needs partition=")
        if entry.designs_on_model:
            def make(q_t, name=name):
                return Allocated(registry.make(name, partition, set_point=SetPoint(q_t),
                                               model=design_arm, defaults=defaults))
            out[name] = make
        else:
            out[name] = Allocated(registry.make(name, partition, defaults=defaults))
    return out

