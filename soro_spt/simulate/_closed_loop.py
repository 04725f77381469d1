r"""The closed loop: nested scans over slow and fast periods, one runner for every
controller (through the protocol of :mod:`soro_spt.control.protocol`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..partition import merge, split
from ._integrate import advance, all_finite, next_dt
from ._plant import block_row_field, full_field
from ._schedule import Sample, Sensor, output, sample, sample_slow_if
from ._settings import Settings
from ._solution import NONFINITE, SUCCESS, Failure, Solution

__all__ = ["run"]


def _plant_args(arm, model, controller, held, u, drive, torque_hold):
    if torque_hold:
        return dict(arm=arm, u=u, drive=drive)
    return dict(arm=arm, model=model, controller=controller, held=held, drive=drive)


@eqx.filter_jit
def run(arm, model, controller, reference, q0, qd0, held0, drive, model_actuation, noise, h,
        cfg: Settings) -> Solution:
    """Simulate ``cfg.num_fast`` fast periods of ``h`` seconds (a traced scalar) from
    ``(q0, qd0)`` and the controller's ``held0`` (``None``: ``controller.init``);
    ``drive`` (:mod:`soro_spt.simulate._drive`) turns the written command into the
    plant's force; ``model_actuation`` is the controller's model of the actuators
    (``None``: none). Arguments checked."""
    m = cfg.slow_every
    ctrl_arm = arm if model is None else model
    torque_hold = cfg.hold == "torque"
    decomposed = cfg.plant == "decomposed"
    part = controller.partition if decomposed else None
    sensor = Sensor(cfg.delay, noise)
    fast_row = block_row_field(part, fast=True) if decomposed else None
    # The sample reads the plant's true state with the plant's own model: its terms are
    # the plant's at the period's start, so the solver's first stage reuses them (not in
    # reverse mode: advance evaluates it there, docs/sweeps.md).
    share_first_stage = (not decomposed and model is None and not cfg.delay
                         and noise is None and cfg.differentiation != "reverse"
                         and cfg.solver.takes_first_stage())
    slow_row = block_row_field(part, fast=False) if decomposed else None

    def point(k, y, past):
        t = k * h
        measured, past = sensor.read(k, y, past)
        return Sample(ctrl_arm, t, measured, reference(t), model_actuation), past

    cap = cfg.stability_cap

    def fast_period(carry, j, k):
        y, held, past, dt, probe, fail = carry
        first = (k == 0) & (j == 0)
        at, past = point(k * m + j, y, past)
        if not decomposed:  # the slow layer first, when its rate ticks
            held = sample_slow_if(controller, at, held, j == 0)
        held = sample(controller, at, held, "fast")
        command, u = output(controller, at, held, torque_hold, drive)
        records = dict(controller.diagnostics(at.terms, at.q, at.qd, at.ref, held),
                       **drive.records(command, u))
        fail = fail.record(jnp.where(all_finite(u), SUCCESS, NONFINITE), at.t, *y)
        args = _plant_args(arm, model, controller, held, u, drive, torque_hold)
        if decomposed:
            (q_f, q_s), (qd_f, qd_s) = split(part, y[0]), split(part, y[1])
            args.update(frozen=(q_s, qd_s), coupling=controller.coupling(held)[0])
            (q_f, qd_f), steps, acc, code, probe = advance(
                fast_row, (q_f, qd_f), at.t, h, args, dt, fail.failed, cfg, probe=probe,
                first=first)
            y1 = (merge(part, q_f, q_s), merge(part, qd_f, qd_s))
        else:
            f0 = ((y[1], at.terms.accelerations(drive.force(arm, y[0], u)))
                  if share_first_stage else None)
            y1, steps, acc, code, probe = advance(full_field, y, at.t, h, args, dt,
                                                  fail.failed, cfg, f0=f0, probe=probe,
                                                  first=first)
        fail = fail.record(code, at.t, *y)
        out = dict(q=y[0], qd=y[1], u=u, num_steps=steps, records=records)
        return (y1, held, past, next_dt(h, acc, dt), probe, fail), out

    def slow_period(carry, k):
        y, held, past, dt, dt_slow, probe, probe_slow, fail = carry
        if decomposed:  # the slow layer, and what the slow thread holds over the period
            at, _ = point(k * m, y, past)  # the same reading as the first fast sample's
            held = sample(controller, at, held, "slow")
            held_tick = sample(controller, at, held, "fast")
            u_tick = output(controller, at, held_tick, torque_hold, drive)[1]
        (y1, held, past, dt, probe, fail), out = jax.lax.scan(
            lambda c, j: fast_period(c, j, k), (y, held, past, dt, probe, fail), jnp.arange(m))
        if decomposed:
            (q_f, q_s), (qd_f, qd_s) = split(part, y[0]), split(part, y[1])
            args = _plant_args(arm, model, controller, held_tick, u_tick, drive, torque_hold)
            args.update(frozen=(q_f, qd_f), coupling=controller.coupling(held_tick)[1])
            (q_s, qd_s), steps, acc, code, probe_slow = advance(
                slow_row, (q_s, qd_s), at.t, m * h, args, dt_slow, fail.failed, cfg,
                probe=probe_slow, first=k == 0)
            fail = fail.record(code, at.t, *y)
            y1 = (merge(part, split(part, y1[0])[0], q_s), merge(part, split(part, y1[1])[0], qd_s))
            dt_slow = next_dt(m * h, acc, dt_slow)
            out["num_slow_steps"] = steps
        return (y1, held, past, dt, dt_slow, probe, probe_slow, fail), out

    y0 = (q0, qd0)
    past0 = sensor.init(y0)
    first, _ = point(0, y0, past0)
    if held0 is None:
        held0 = controller.init(*first.args())
    probes = (None, None)
    if cap is not None:  # one power-iteration vector per integrated field
        if decomposed:
            (q_f, q_s), (qd_f, qd_s) = split(part, q0), split(part, qd0)
            probes = (cap.start((q_f, qd_f)), cap.start((q_s, qd_s)))
        else:
            probes = (cap.start(y0), None)
    carry0 = (y0, held0, past0, jnp.asarray(h, q0.dtype), jnp.asarray(m * h, q0.dtype),
              *probes, Failure.none(q0))
    (yT, heldT, _, _, _, _, _, fail), out = jax.lax.scan(jax.checkpoint(slow_period), carry0,
                                                    jnp.arange(cfg.num_slow))
    n = cfg.num_fast
    flatten = lambda v: v.reshape((n,) + v.shape[2:])  # noqa: E731
    slow_steps = out.pop("num_slow_steps", None)
    out = jax.tree_util.tree_map(flatten, out)
    cat = lambda a, b: jnp.concatenate([a, b[None]], 0)  # noqa: E731
    return Solution(ts=h * jnp.arange(n + 1, dtype=q0.dtype), q=cat(out["q"], yT[0]),
                    qd=cat(out["qd"], yT[1]), u=out["u"], records=out["records"],
                    num_steps=out["num_steps"],
                    num_slow_steps=slow_steps, status=fail.status, failure_time=fail.time,
                    failure_q=fail.q, failure_qd=fail.qd, held=heldT)
