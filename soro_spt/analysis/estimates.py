"""Laws behind their state estimate, for the batched experiments: every kind of law
:func:`~soro_spt.analysis.actuated_controllers` returns (one per target, one for all,
made at its target) wrapped in :class:`~soro_spt.control.Estimated`, one filter per
target."""

from __future__ import annotations

import jax.numpy as jnp

from ..control import Controller, Estimated, SetPoint

__all__ = ["estimated_controllers"]


def estimated_controllers(controllers: dict, targets, model, *, h_fast: float, q_std, qd_std,
                          delay: float = 0.0, **design) -> dict:
    """Each of ``controllers`` (as :func:`actuated_controllers` returns them) behind its
    state estimate: :meth:`~soro_spt.control.Estimated.design` on the controller's arm
    ``model`` at each target (the filter linearised there), one per target, with the
    sensor's noise ``q_std``, ``qd_std``, the ``delay`` (s) and ``design``'s keywords
    (``acceleration_std``, ``disturbance_std``, ...). The RK4 substeps are the most any
    target needs (one static count, so the designs stack into one batch); a law designed
    inside the batch (a function of the target) is designed there with them.
    """
    targets = [jnp.asarray(q) for q in targets]
    if "substeps" not in design:
        # the stiffest of the targets (substeps_for takes them as points of a path)
        design = dict(design, substeps=Estimated.substeps_for(model, jnp.stack(targets),
                                                              h_fast))
    kw = dict(h_fast=h_fast, q_std=q_std, qd_std=qd_std, delay=delay, **design)

    def wrap(ctrl, q_t):
        return Estimated.design(ctrl, model, SetPoint(q_t), q_design=q_t, **kw)

    out = {}
    for name, ctrl in controllers.items():
        if isinstance(ctrl, (list, tuple)):
            out[name] = [wrap(c, q) for c, q in zip(ctrl, targets)]
        elif isinstance(ctrl, Controller):
            out[name] = [wrap(ctrl, q) for q in targets]
        else:
            out[name] = lambda q_t, make=ctrl: wrap(make(q_t), q_t)
    return out
