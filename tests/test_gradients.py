"""Gradients you can trust: the closed loop's derivative against central differences
over controllers, holds, plants, solvers, periods, horizons and both modes
(``soro_spt.analysis.check_gradient``), the cause of the wrong gradient (steps outside
the explicit method's stability region) shown with the cap taken off, and the check
itself (closed forms, a wrong derivative caught, bad input).

The pairwise rows cover every pair of (controller, hold, solver, period, mode) values
once: eight programs instead of the 64 of the whole product. ``pytest -m
gradient_matrix`` runs the whole product (docs/tuning.md, "Gradients you can trust").
"""

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from soro_spt import measures
from soro_spt.analysis import GradientMismatch, check_gradient
from soro_spt.control import (ComputedTorqueController, FastBackstepping, PDController,
                              RobustStrainRegulator, SetPoint, SlowBackstepping,
                              SPTController)
from soro_spt.partition import Partition
from soro_spt.simulate import _settings
from soro_spt.tune import tune

PIECES = 2
ARM = soro_spt.paper_arm(PIECES)
PART = Partition.proximal(PIECES, 1)
STRAIN = [0.0, 0.0, 0.2, 1.0, 0.3, 0.0]
REF = SetPoint.uniform(PIECES, STRAIN)
#: Log gains differentiated, per controller.
GAINS = {"pd": {"kp": 40.0, "kd": 20.0}, "spt": {"kp": 5.0, "kd": 0.5, "tau": 1.0},
         "ct": {"kp": 5.0, "kd": 0.5, "tau": 1.0}, "robust": {"omega": 6.0, "zeta": 1.0}}
#: The horizon per period (the cost is checked at its half and at its end).
HORIZON = {0.05: 1.0, 0.01: 0.2}
TOLERANCE = 1e-5


def _controller(name, g):
    if name == "pd":
        return PDController(g["kp"], g["kd"])
    if name == "robust":
        return RobustStrainRegulator.shaped(PART, ARM, REF.q, omega=g["omega"], zeta=g["zeta"])
    fast, slow = FastBackstepping(g["kp"], g["kd"]), SlowBackstepping(tau=g["tau"])
    return (SPTController if name == "spt" else ComputedTorqueController)(PART, fast, slow)


def _first(sol, n):
    """The first ``n`` periods of ``sol``."""
    return eqx.tree_at(lambda s: (s.ts, s.q, s.qd, s.u), sol,
                       (sol.ts[:n + 1], sol.q[:n + 1], sol.qd[:n + 1], sol.u[:n]))


def costs(name, *, hold, solver, h, mode, plant="full", pieces=PIECES, t1=None):
    """``log gains -> (J over the first half of the horizon, J over all of it)`` (the
    small arm, or the paper's arm of ``pieces`` pieces for PD)."""
    t1 = HORIZON[h] if t1 is None else t1
    n = int(round(t1 / h))
    arm, ref = ARM, REF
    if pieces != PIECES:
        arm, ref = soro_spt.paper_arm(pieces), SetPoint.uniform(pieces, STRAIN)

    def f(theta):
        g = {k: jnp.exp(v) for k, v in theta.items()}
        sol = soro_spt.simulate(arm, _controller(name, g), ref, t1=t1, h_fast=h, slow_every=1,
                                hold=hold, plant=plant, throw=False, differentiation=mode,
                                solver=soro_spt.stiff_solver() if solver == "stiff" else None)
        w = dict(Q=1.0, R=0.01, r=1e-6)
        return jnp.stack([measures.cost(_first(sol, n // 2), ref, **w),
                          measures.cost(sol, ref, **w)])

    return f


def _theta(name):
    return {k: jnp.log(jnp.asarray(v, jnp.float64)) for k, v in GAINS[name].items()}


def _assert_right(name, mode, **config):
    res = check_gradient(costs(name, mode=mode, **config), _theta(name), modes=(mode,))
    assert np.all(np.isfinite(res.value))
    assert res.max_error < TOLERANCE, res.report()
    return res


#: Every pair of values of (controller, hold, solver, period, mode) in some row.
PAIRWISE = [
    ("pd", "acceleration", "dopri5", 0.05, "forward"),
    ("pd", "torque", "stiff", 0.01, "reverse"),
    ("spt", "acceleration", "stiff", 0.01, "forward"),
    ("spt", "torque", "dopri5", 0.05, "reverse"),
    ("ct", "acceleration", "dopri5", 0.01, "reverse"),
    ("ct", "torque", "stiff", 0.05, "forward"),
    ("robust", "acceleration", "stiff", 0.05, "reverse"),
    ("robust", "torque", "dopri5", 0.01, "forward"),
]


def test_the_rows_cover_every_pair():
    values = [sorted({r[i] for r in PAIRWISE}, key=str) for i in range(5)]
    for i, j in itertools.combinations(range(5), 2):
        seen = {(r[i], r[j]) for r in PAIRWISE}
        assert seen == set(itertools.product(values[i], values[j])), (i, j)


#: The stiff PD loop where the uncapped gradient fails: the paper's arm, 3 pieces, 3 s.
STIFF = dict(hold="acceleration", solver="dopri5", h=0.05, pieces=3, t1=3.0)


@pytest.mark.parametrize("mode", ["forward", pytest.param("reverse", marks=pytest.mark.slow)])
def test_stiff_pd_loop_gradient_matches_differences(mode):
    """The loop on which the gradient was wrong by 1e6 (forward) and NaN (reverse)."""
    _assert_right("pd", mode, **STIFF)


@pytest.mark.slow
@pytest.mark.parametrize("name,hold,solver,h,mode", PAIRWISE)
def test_pairwise_gradient_matches_differences(name, hold, solver, h, mode):
    _assert_right(name, mode, hold=hold, solver=solver, h=h)


@pytest.mark.slow
@pytest.mark.parametrize("hold", ["acceleration", "torque"])
def test_decomposed_plant_gradient_matches_differences(hold):
    _assert_right("spt", "forward", hold=hold, solver="dopri5", h=0.05, plant="decomposed")


@pytest.mark.slow
@pytest.mark.gradient_matrix
@pytest.mark.parametrize("name,hold,solver,h,mode", list(itertools.product(
    GAINS, ["acceleration", "torque"], ["dopri5", "stiff"], [0.05, 0.01],
    ["forward", "reverse"])))
def test_gradient_matrix(name, hold, solver, h, mode):
    _assert_right(name, mode, hold=hold, solver=solver, h=h)


@pytest.mark.slow
def test_without_the_stability_cap_the_stiff_gradient_is_wrong(monkeypatch):
    """The cause: on the stiff PD loop Dopri5's error control takes steps outside its
    stability region; the solution is right, its tangent is not. With the cap taken off
    the same check fails by orders of magnitude more than the tolerance."""
    monkeypatch.setattr(_settings.Settings, "stability_cap", property(lambda self: None))
    jax.clear_caches()  # the capped program of the same settings may be cached in memory
    try:
        res = check_gradient(costs("pd", mode="forward", **STIFF), _theta("pd"),
                             modes=("forward",))
    finally:
        monkeypatch.undo()
        jax.clear_caches()  # later tests must not get the uncapped program
    assert res.max_error > 1e3 * TOLERANCE, res.report()


def test_a_run_not_declared_differentiated_refuses_a_derivative():
    f = costs("pd", hold="torque", solver="dopri5", h=0.05, mode=None)
    with pytest.raises(Exception, match="differentiation=None"):
        jax.jvp(f, (_theta("pd"),), (_theta("pd"),))


def test_check_gradient_on_closed_forms_and_a_wrong_derivative():
    p = {"a": jnp.asarray(0.7), "b": jnp.asarray([1.5, -0.3])}
    f = lambda p: p["a"] ** 3 + jnp.sum(jnp.sin(p["b"]))  # noqa: E731
    res = check_gradient(f, p)
    want = np.array([3 * 0.7 ** 2, np.cos(1.5), np.cos(-0.3)])
    np.testing.assert_allclose(res.differences, want, rtol=1e-9)
    for mode in ("forward", "reverse"):
        np.testing.assert_allclose(res.derivatives[mode], want, rtol=1e-14)
    assert res.max_error < 1e-9

    @jax.custom_jvp
    def wrong(x):
        return x ** 2

    wrong.defjvp(lambda x, t: (x[0] ** 2, 2.001 * x[0] * t[0]))  # off by 5e-4 relative
    with pytest.raises(GradientMismatch, match="differences") as err:
        check_gradient(lambda p: wrong(p["x"]), {"x": jnp.asarray(2.0)}, tolerance=1e-5)
    assert "4.002" in str(err.value) and "forward" in str(err.value)


def test_check_gradient_bad_input():
    f = lambda p: jnp.log(p["x"])  # noqa: E731
    with pytest.raises(ValueError, match=r"not finite at params - 2 along \['x'\]"):
        check_gradient(f, {"x": jnp.asarray(1.0)}, step=2.0)
    with pytest.raises(ValueError, match="not finite at params"):
        check_gradient(f, {"x": jnp.asarray(-1.0)})
    with pytest.raises(ValueError, match="modes"):
        check_gradient(f, {"x": jnp.asarray(1.0)}, modes=("sideways",))
    with pytest.raises(ValueError, match="step"):
        check_gradient(f, {"x": jnp.asarray(1.0)}, step=0.0)
    with pytest.raises(ValueError, match="directions"):
        check_gradient(f, {"x": jnp.asarray(1.0)}, directions=np.ones((1, 3)))


def test_tune_check_raises_with_both_numbers():
    @jax.custom_jvp
    def wrong(x):
        return jnp.sum((x - 1.0) ** 2)

    wrong.defjvp(lambda x, t: (wrong(x[0]), 3.0 * jnp.sum((x[0] - 1.0) * t[0])))
    with pytest.raises(GradientMismatch, match=r"tune\(check=True\).*gains.*mode 'forward'"):
        tune(lambda g: wrong(g["k"]), {"k": 2.0}, steps=1, mode="forward", check=True)
    right = tune(lambda g: jnp.sum((g["k"] - 1.0) ** 2), {"k": 2.0}, steps=1,
                          check=True)
    assert right.grads["k"][0] == pytest.approx(2.0)
