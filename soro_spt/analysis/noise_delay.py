"""Noise and delay together on a sampled loop: the regulator shaped on a model with
errors, measured with white noise and a delay, and the same regulator behind its
estimator (:class:`soro_spt.control.Estimated`). :class:`NoiseDelayLoop` holds the
loop's settings; the four studies of ``experiments.noise_delay`` return its rows:

- :func:`noise_delay_table`: the raw regulator with a torque bound, the delay, the
  noise, both, both with a wider bound; then the estimated law with both;
- :func:`noise_delay_growth`: no noise; the rest strain plus ``eps`` times a seeded
  Gaussian, with and without the delay: the largest out-of-plane strain;
- :func:`noise_delay_floor`: from the target, the noisy run's stationary error, raw and
  estimated (and the linearisation's predicted floor);
- :func:`noise_delay_box`: the estimated law on a box's members, one compiled program.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import measures
from ..arm import rest_strain
from ..control import Estimated, ScheduledStrainRegulator
from ..simulate import Noise, simulate
from .metrics import finite_or_none, metrics, peak_strain, run_row, stationary_error
from .model_error import box_members, model_arm, model_error_run, run_members
from .noise import noise_floor
from .runs import restarted

__all__ = ["NoiseDelayLoop", "noise_delay_table", "noise_delay_growth", "noise_delay_floor",
           "noise_delay_box"]

#: The numbers of a box member's row (of :func:`~soro_spt.analysis.model_error_run`).
_BOX_KEYS = ("status", "final_error", "settling_time", "peak_error", "peak_torque",
             "failure_time")


def _clean(x):
    """A float, ``None`` where it is not finite (of each value, for a dict)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    return finite_or_none(x)


class NoiseDelayLoop:
    """A sampled loop with measurement noise and delay, its regulator on a model.

    **Arguments:** ``arm``: the plant; ``reference``: its set point; ``regulator``:
    ``model -> controller`` (the law shaped on the controller's model); ``h_fast``,
    ``slow_every``, ``t1``, ``hold``: :func:`soro_spt.simulate`'s; ``noise``: the
    measurement noise's ``(q_std, qd_std)``; ``noise_seed``: its seed; ``delay``: the
    measurement delay (s); ``estimator``: :meth:`Estimated.design`'s keywords
    (``acceleration_std``, ``disturbance_std``, ``substeps``, ...) and ``path_points``
    (``K >= 2``: the filter's gain designed at ``K`` points of a
    :class:`~soro_spt.control.ScheduledStrainRegulator`'s path from the plant's rest
    strain, evenly spaced in time over its ramp, :meth:`Estimated.design`'s gain along a
    path; 0 or absent: one gain, at the set point); ``floor``: the
    settling rule's noise floor (strain; :func:`~soro_spt.analysis.metrics`);
    ``solver``: the other keywords of :func:`soro_spt.simulate` (``rtol``, ...).
    """

    def __init__(self, arm, reference, regulator, *, h_fast: float, slow_every: int,
                 t1: float, noise=(0.0, 0.0), noise_seed: int = 0, delay: float = 0.0,
                 estimator=None, floor: float = 0.0, hold: str = "torque", **solver):
        if not callable(regulator):
            raise TypeError(f"NoiseDelayLoop: regulator must be a function model -> "
                            f"controller, got {type(regulator).__name__}")
        q_std, qd_std = (float(v) for v in noise)
        self.arm, self.reference, self.make_regulator = arm, reference, regulator
        self.h_fast, self.slow_every, self.t1 = h_fast, slow_every, float(t1)
        self.noise_std, self.noise_seed = (q_std, qd_std), int(noise_seed)
        self.delay, self.floor = float(delay), floor
        self.estimator = dict(estimator or {})
        self.settings = dict(h_fast=h_fast, slow_every=slow_every, hold=hold, **solver)

    def regulator(self, model):
        """The regulator shaped on ``model``."""
        return self.make_regulator(model)

    def estimated(self, model, substeps=None):
        """The regulator on ``model`` behind its estimator (:meth:`Estimated.design` with
        the loop's noise, delay and estimator keywords; ``substeps``: the RK4 steps where
        the keywords do not give them, e.g. for a traced model)."""
        kw = dict(self.estimator)
        if substeps is not None:
            kw["substeps"] = kw.get("substeps", substeps)
        regulator = self.regulator(model)
        kw.update(self.path_design(regulator, kw.pop("path_points", 0)))
        q_std, qd_std = self.noise_std
        return Estimated.design(regulator, model, self.reference,
                                h_fast=self.h_fast, delay=self.delay,
                                q_std=max(q_std, 1e-12), qd_std=max(qd_std, 1e-12), **kw)

    def path_design(self, regulator, points) -> dict:
        """``q_design``, ``t_design`` of :meth:`Estimated.design` at ``points`` instants
        evenly spaced over ``regulator``'s ramp, its path from the plant's rest strain
        (the runs' initial state); ``{}`` for ``points`` 0."""
        if not points:
            return {}
        if isinstance(points, bool) or not (isinstance(points, int) and points >= 2):
            raise ValueError(f"NoiseDelayLoop: path_points must be an integer >= 2 (or 0: "
                             f"one gain), got {points!r}")
        if not isinstance(regulator, ScheduledStrainRegulator):
            raise ValueError(f"NoiseDelayLoop: path_points needs a regulator with a path "
                             f"(ScheduledStrainRegulator: a ramp > 0), got "
                             f"{type(regulator).__name__}")
        times = jnp.linspace(0.0, 1.0, points) * regulator.ramp
        q_from, target = rest_strain(self.arm), self.reference(0.0)
        path = jax.vmap(lambda t: regulator.path(t, target, q_from, 0.0)[0])(times)
        return dict(q_design=path, t_design=times)

    def predicted(self, controller, model):
        """:func:`~soro_spt.analysis.noise_floor` of ``controller`` on this loop (slow)."""
        q_std, qd_std = self.noise_std
        return noise_floor(self.arm, controller, self.reference, q_std=q_std, qd_std=qd_std,
                           h_fast=self.h_fast, slow_every=self.slow_every, delay=self.delay,
                           hold=self.settings["hold"], model=model)

    def noise(self, scale: float = 1.0):
        """The loop's :class:`soro_spt.Noise` (times ``scale``), seeded ``noise_seed``."""
        q_std, qd_std = self.noise_std
        return Noise(jax.random.key(self.noise_seed), q_std=scale * q_std,
                     qd_std=scale * qd_std)

    def simulate(self, controller, model, **kw):
        """:func:`soro_spt.simulate` of the plant under ``controller`` (its model
        ``model``) with the loop's settings and ``kw`` (``noise``, ``delay``, ``q0``,
        ...); never raises for a failed run."""
        return simulate(self.arm, controller, self.reference, t1=self.t1, model=model,
                        throw=False, **self.settings, **kw)

    def row(self, sol, **labels) -> dict:
        """:func:`~soro_spt.analysis.run_row` under the settling rule with the loop's
        ``floor``, and ``peak_error`` (the largest ``max_i |q_i - q^d_i|``)."""
        err = np.asarray(measures.strain_error(sol, self.reference))
        row = run_row(sol, self.reference,
                      measured=metrics(sol, self.reference, floor=self.floor), **labels)
        return dict(row, peak_error=_clean(np.nanmax(err)))


def _done(rows, progress):
    if progress is not None:
        progress(rows[-1])


def noise_delay_table(loop: NoiseDelayLoop, model, *, u_max=(600.0, 900.0),
                      progress=None) -> list[dict]:
    """The raw regulator on ``model`` with ``u_max[0]``, the delay, the noise, both,
    both with ``u_max[1]`` (``added``); then the estimated law with both. ``progress``:
    called with each row as it is done."""
    d = loop.delay
    raw = loop.regulator(model)
    cases = [(f"u_max={u_max[0]:g}", dict(u_max=u_max[0])), (f"delay={d:g}", dict(delay=d)),
             ("noise", dict(noise=loop.noise())),
             ("both", dict(noise=loop.noise(), delay=d)),
             (f"both, u_max={u_max[1]:g}", dict(noise=loop.noise(), delay=d, u_max=u_max[1]))]
    rows = []
    for name, kw in cases:
        rows.append(loop.row(loop.simulate(raw, model, **kw), law="raw", added=name))
        _done(rows, progress)
    est = loop.estimated(model)
    sol = loop.simulate(est, model, noise=loop.noise(), delay=d)
    rows.append(loop.row(sol, law=f"estimated ({est.substeps} RK4 substeps)", added="both"))
    _done(rows, progress)
    return rows


def noise_delay_growth(loop: NoiseDelayLoop, model, *, seed: int, eps=(1e-8, 1e-4),
                       components=(0, 1), progress=None) -> list[dict]:
    """No noise; from the rest strain plus ``eps`` (0 first) times a Gaussian seeded
    ``seed`` in every strain, without and with the delay: each run's row with the
    largest ``|q|`` of ``components`` (default ``kappa_x, kappa_y``, out of the plane of
    a planar loop: zero by symmetry unperturbed, up to round-off) ``peak_out_of_plane`` and its time."""
    raw = loop.regulator(model)
    rest = rest_strain(loop.arm)
    direction = jax.random.normal(jax.random.key(seed), rest.shape, rest.dtype)
    rows = []
    for delay in (0.0, loop.delay):
        for e in (0.0,) + tuple(eps):
            sol = loop.simulate(raw, model, delay=delay, q0=rest + e * direction)
            peak, when = peak_strain(sol, components)
            rows.append(dict(loop.row(sol, delay=delay, eps=e),
                             peak_out_of_plane=_clean(peak), peak_out_of_plane_time=when))
            _done(rows, progress)
    return rows


def noise_delay_floor(loop: NoiseDelayLoop, model, *, after: float = 5.0,
                      predict: bool = False, progress=None) -> list[dict]:
    """The noise floor at the target (the settled state of a noise-free delayed run):
    the noisy run's ``mean_error`` and ``largest_error`` after ``after`` s (at most half
    the horizon), raw and estimated; with ``predict``, also the linearisation's
    (:meth:`NoiseDelayLoop.predicted`: ``predicted_floor``, ``predicted_floor_95``,
    ``predicted_rms``, ``spectral_radius``; slow)."""
    d = loop.delay
    raw = loop.regulator(model)
    settled = loop.simulate(raw, model, delay=d)
    q0, qd0 = settled.q[-1], settled.qd[-1]
    inner = restarted(settled.held, float(settled.ts[-1]))
    est = loop.estimated(model)
    rows = []
    for law, ctrl, held in (("raw", raw, inner),
                            ("estimated", est, est.taking_over(inner, q0, qd0))):
        sol = loop.simulate(ctrl, model, delay=d, noise=loop.noise(), q0=q0, qd0=qd0,
                            held0=held)
        stationary = stationary_error(sol, loop.reference, min(after, loop.t1 / 2))
        rows.append(dict(loop.row(sol, law=law, start="target"), **_clean(stationary)))
        if predict:
            fl = loop.predicted(ctrl, model)
            rows[-1].update(predicted_floor=fl.final_error, predicted_floor_95=fl.final_error_95,
                            predicted_rms=fl.rms, spectral_radius=fl.spectral_radius)
        _done(rows, progress)
    return rows


def noise_delay_box(loop: NoiseDelayLoop, box, groups=("nominal", "singles", "corners"), *,
                    estimated: bool = True, predict: bool = False, progress=None,
                    predicted=None):
    """The estimated law on the members of ``box`` (:func:`box_members` of ``groups``),
    one compiled program run per member, its RK4 substeps those of the stiffest member's
    model (a traced model cannot say).

    **Arguments:** ``estimated``: the regulator behind its estimator (default) or
    reading the raw, noisy and delayed measurements (``False``: no substeps, no
    predicted floor); ``predict``: first the estimated loop's predicted floor on the exact
    model (slow), the settling rule's floor of every member (else the loop's);
    ``progress``: called with each member's row as it is done; ``predicted``: called
    with the :class:`~soro_spt.analysis.NoiseFloor` and its wall time (s) once predicted.

    **Returns:** ``(rows, seconds)``: per member its name, errors, status, final error,
    settling time, peak error, peak torque, failure time, ``substeps`` and ``floor``;
    the members' wall time.
    """
    members = box_members(box, groups)
    pieces = loop.arm.num_pieces
    if not estimated and predict:
        raise ValueError("noise_delay_box: predict is the estimated loop's floor; the raw "
                         "regulator (estimated=False) has none here")
    substeps, floor = None, loop.floor
    if estimated:
        # The stiffest member's modes at the set point, or along the path the gain follows.
        path = loop.path_design(loop.regulator(model_arm(pieces, {})),
                                loop.estimator.get("path_points", 0)).get("q_design")
        substeps = max(Estimated.substeps_for(model_arm(pieces, e),
                                              loop.reference if path is None else path,
                                              loop.h_fast)
                       for _, e in members)
    law = (lambda m: loop.estimated(m, substeps)) if estimated else loop.regulator
    if predict:
        exact = model_arm(pieces, {})
        t0 = time.perf_counter()
        fl = loop.predicted(loop.estimated(exact, substeps), exact)
        floor = fl.final_error
        if predicted is not None:
            predicted(fl, time.perf_counter() - t0)

    def member(errors):
        out = model_error_run(loop.arm, loop.reference, pieces, errors, law, t1=loop.t1,
                              floor=floor, noise=loop.noise(), delay=loop.delay,
                              **loop.settings)
        return {k: out[k] for k in _BOX_KEYS}

    t0 = time.perf_counter()
    rows = run_members(member, members, progress=progress)
    seconds = time.perf_counter() - t0
    return [dict(r, substeps=substeps, floor=floor) for r in rows], seconds
