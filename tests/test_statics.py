"""Static equilibrium (soro_spt.equilibrium) and the elastica reference.

The equilibrium tests share one compilation: 2-piece cantilevers (``cantilever_arm``:
dcm material, gravity off, tip load along base +y) with the default solver settings;
the load, ``max_load_steps`` and ``min_load_step`` are traced, so they do not recompile.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt.oracles import elastica
from soro_spt.oracles.cases import cantilever_arm, pcs_prediction
from soro_spt.statics import EquilibriumError

LENGTH = 2.0


def _arm(N=2, force=10.0):
    return cantilever_arm(N, LENGTH, force)


def _hessian(arm, q):
    """``H = -ds/dq`` at rest (the potential energy's Hessian)."""
    return -jax.jacfwd(lambda q: ss.noncontrol_forces(arm, q, jnp.zeros_like(q)))(q)


def _tip(arm, q):
    g = np.asarray(ss.tip_pose(arm, q))
    return g[0, 3], g[1, 3], math.atan2(g[1, 0], g[0, 0])


@pytest.mark.slow
def test_residual_is_round_off():
    arm = _arm(force=10.0)
    q, info = ss.equilibrium(arm, return_info=True)
    s = ss.noncontrol_forces(arm, q, jnp.zeros_like(q))
    elastic = arm.stiffness * (q - ss.rest_strain(arm))
    # The elastic force balances the load (|elastic| ~ 10 N m); round-off of s is ~1e-16 of it.
    assert float(jnp.max(jnp.abs(s))) < 1e-13 * float(jnp.max(jnp.abs(elastic)))
    assert float(info.residual) < 1e-14 and bool(info.converged)
    assert float(info.force_residual) == pytest.approx(float(jnp.max(jnp.abs(s))), rel=1e-6, abs=1e-14)
    # A stable equilibrium: H positive definite.
    assert np.linalg.eigvalsh(np.asarray(_hessian(arm, q))).min() > 0


@pytest.mark.slow
def test_small_load_matches_linear_pcs():
    # 1 mN: deflection 1.5e-4 L, geometric nonlinearity ~ (y/L)^2 = 2e-8 of the linear value.
    for N in (1, 2):
        arm = _arm(N, force=1e-3)
        q, info = ss.equilibrium(arm, return_info=True)
        y = float(ss.tip_pose(arm, q)[1, 3])
        assert abs(y / pcs_prediction(arm) - 1) < 2e-7, (N, y)
        assert int(info.load_steps) == 1 and int(info.attempts) == 1  # no continuation needed


def test_constant_generalised_force_is_balanced():
    arm = _arm(force=0.0)
    u = jnp.zeros(arm.dof).at[2].set(3.0).at[8].set(-1.0)  # bending moments on kz of both pieces
    q = ss.equilibrium(arm, u)
    s = ss.noncontrol_forces(arm, q, jnp.zeros_like(q))
    np.testing.assert_allclose(np.asarray(s + u), 0.0, atol=1e-12)
    # No load but u: the response is linear elastic, q - q* = K^{-1} u (PCS strains are exact).
    np.testing.assert_allclose(np.asarray(q - ss.rest_strain(arm)), np.asarray(u / arm.stiffness),
                               atol=1e-14)


@pytest.mark.slow
def test_load_continuation_succeeds_where_one_newton_solve_fails():
    arm = _arm(force=60.0)  # F L^2 / (E J) = 28
    # One Newton solve from the rest strain, with the stability gate: at the straight rod the
    # transverse load couples twist and out-of-plane bending into an indefinite H, so the
    # Cholesky step fails and nothing else is tried.
    with pytest.raises(EquilibriumError) as exc:
        ss.equilibrium(arm, max_load_steps=1)
    msg = str(exc.value)
    assert "reached load fraction 0 of 1" in msg and "residual" in msg and "1 solves in all" in msg
    # With continuation: several load steps, a stable equilibrium, the tip towards the load.
    q, info = ss.equilibrium(arm, return_info=True)
    assert bool(info.converged) and int(info.load_steps) > 1 and int(info.attempts) > int(info.load_steps)
    assert float(info.residual) < 1e-13
    assert np.linalg.eigvalsh(np.asarray(_hessian(arm, q))).min() > 0
    x, y, theta = _tip(arm, q)
    assert x > 0 and y > 1.5 and abs(theta - math.pi / 2) < 0.1  # measured: (0.63, 1.68), 90.0 deg


def test_failure_reports_residual_and_what_was_tried():
    arm = _arm(force=60.0)
    with pytest.raises(EquilibriumError) as exc:
        ss.equilibrium(arm, max_load_steps=3, min_load_step=0.5)
    msg = str(exc.value)
    assert "did not converge" in msg and "max|K^-1 (s(q, 0) + u)| =" in msg
    assert "max_load_steps=3" in msg and "min_load_step=0.5" in msg
    assert isinstance(exc.value, ValueError)
    # throw=False: NaN and the diagnostics instead of an exception.
    q, info = ss.equilibrium(arm, max_load_steps=3, min_load_step=0.5, throw=False, return_info=True)
    assert bool(jnp.all(jnp.isnan(q))) and not bool(info.converged)
    assert 0 <= float(info.load_fraction) < 1 and np.isfinite(float(info.residual))


@pytest.mark.slow
def test_gradients_match_central_differences():
    base = _arm(force=10.0)

    @jax.jit  # one compilation for the four difference quotients
    def tip(young, fy):
        arm = eqx.tree_at(lambda a: (a.young, a.tip_force), base, (young, jnp.array([0.0, fy, 0.0])))
        # throw=False: no host callback, so the persistent cache keeps the program (a
        # failure would be NaN, which the comparisons below reject)
        return ss.tip_pose(arm, ss.equilibrium(arm, throw=False))[:2, 3]

    E0, F0 = float(base.young), 10.0
    dE, dF = jax.jacfwd(tip, argnums=(0, 1))(E0, F0)
    # Central differences on the (round-off accurate) equilibria: truncation ~ h^2 ~ 1e-8
    # relative, round-off ~ 1e-15 / 1e-4.
    hE, hF = 1e-4 * E0, 1e-4 * F0
    fdE = (tip(E0 + hE, F0) - tip(E0 - hE, F0)) / (2 * hE)
    fdF = (tip(E0, F0 + hF) - tip(E0, F0 - hF)) / (2 * hF)
    np.testing.assert_allclose(np.asarray(dE), np.asarray(fdE), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(dF), np.asarray(fdF), rtol=1e-6)
    # Reverse mode through the implicit function theorem agrees with forward mode.
    gF = jax.grad(lambda fy: tip(E0, fy)[1])(F0)
    assert float(gF) == pytest.approx(float(dF[1]), rel=1e-10)
    # The root does not depend on the starting point: no tangent from q0 alone.
    q0 = ss.rest_strain(base)
    _, dq = jax.jvp(lambda q0: ss.equilibrium(base, q0=q0, throw=False), (q0,),
                    (jnp.ones_like(q0),))
    np.testing.assert_array_equal(np.asarray(dq), 0.0)


@pytest.mark.slow
def test_derivative_programs_call_no_host_callback():
    """The implicit-function-theorem derivatives, forward and reverse, compile to programs
    without a host callback (JAX's persistent cache never keeps a program with one; each
    holds the solve itself, with ``throw=False``)."""
    base = _arm(force=10.0)

    def tip_y(fy):
        arm = eqx.tree_at(lambda a: a.tip_force, base, jnp.array([0.0, fy, 0.0]))
        return ss.tip_pose(arm, ss.equilibrium(arm, throw=False))[1, 3]

    for f in (jax.grad(tip_y), jax.jacfwd(tip_y)):
        program = jax.jit(f).lower(10.0).as_text()
        assert "while" in program  # the search is in it
        assert "callback" not in program


@pytest.mark.slow
def test_jit_and_vmap():
    base = _arm(force=10.0)

    @jax.jit
    def solve(fy):
        arm = eqx.tree_at(lambda a: a.tip_force, base, jnp.array([0.0, fy, 0.0]))
        q, info = ss.equilibrium(arm, throw=False, return_info=True, max_load_steps=4)
        return ss.tip_pose(arm, q)[1, 3], info.converged

    # 1 mN converges in one solve; 60 N needs more than 4 solves: NaN for that member only.
    y, ok = jax.vmap(solve)(jnp.array([1e-3, 60.0]))
    assert bool(ok[0]) and not bool(ok[1])
    assert float(y[0]) == pytest.approx(pcs_prediction(cantilever_arm(2, LENGTH, 1e-3)), rel=2e-7)
    assert bool(jnp.isnan(y[1]))
    # throw=True under jit: the outcome is known only at run time, where equinox's check fires.
    with pytest.raises(Exception, match="soro_spt.equilibrium did not converge"):
        jax.block_until_ready(jax.jit(lambda arm: ss.equilibrium(arm, max_load_steps=1))(_arm(force=60.0)))


def test_bad_inputs_name_the_argument():
    arm = _arm()
    with pytest.raises(TypeError, match="arm must be a soro_spt.Arm"):
        ss.equilibrium("arm")
    with pytest.raises(ValueError, match=r"u must have shape \(12,\).*got shape \(6,\)"):
        ss.equilibrium(arm, jnp.zeros(6))
    with pytest.raises(ValueError, match=r"q0 must have shape \(12,\)"):
        ss.equilibrium(arm, q0=jnp.zeros(3))
    with pytest.raises(ValueError, match="u must be finite"):
        ss.equilibrium(arm, jnp.full(12, jnp.nan))
    with pytest.raises(ValueError, match="rtol must be a number > 0, got -1"):
        ss.equilibrium(arm, rtol=-1)
    with pytest.raises(ValueError, match="max_steps must be an integer > 0, got 2.5"):
        ss.equilibrium(arm, max_steps=2.5)
    with pytest.raises(ValueError, match=r"min_load_step must be a number in \(0, 1\], got 2"):
        ss.equilibrium(arm, min_load_step=2)
    with pytest.raises(ValueError, match="stable must be True or False, got 'yes'"):
        ss.equilibrium(arm, stable="yes")


# ---------------------------------------------------------------- the elastica reference

def _paper_material():
    E, nu, r = 110e3, 0.45, 0.1
    A, J = math.pi * r**2, math.pi * r**4 / 4
    return E * J, E * A, E / (2 * (1 + nu)) * A


def test_elastica_inextensible_limit_matches_the_first_integral():
    # Stiff stretch and shear (1e16 N): the Reissner rod is the classical elastica, whose
    # first integral is an independent quadrature (reference.elastica.inextensible_cantilever).
    a = 4.63
    sol = elastica.cantilever(1.0, 1.0, 1e16, 1e16, (0.0, a))
    x, y, theta = elastica.inextensible_cantilever(a)
    assert abs(sol.tip[0] - x) < 1e-12 and abs(sol.tip[1] - y) < 1e-12
    assert abs(sol.rotation - theta) < 1e-12
    assert sol.error < 1e-12


def test_elastica_small_load_is_timoshenko():
    EJ, EA, GA = _paper_material()
    F = 1e-6
    sol = elastica.cantilever(LENGTH, EJ, EA, GA, (0.0, F))
    linear = F * LENGTH**3 / (3 * EJ) + F * LENGTH / GA
    assert sol.tip[1] == pytest.approx(linear, rel=1e-9)  # geometric nonlinearity ~ (y/L)^2


def test_elastica_of_the_paper_material():
    EJ, EA, GA = _paper_material()
    sol = elastica.cantilever(LENGTH, EJ, EA, GA, (0.0, 10.0))
    assert 10.0 * LENGTH**2 / EJ == pytest.approx(4.63, abs=0.01)
    assert math.degrees(sol.rotation) == pytest.approx(67.74, abs=0.01)
    # Estimated error of the two Richardson extrapolations, and a grid twice as fine.
    assert sol.error < 1e-12
    fine = elastica.cantilever(LENGTH, EJ, EA, GA, (0.0, 10.0), steps=400)
    assert max(abs(a - b) for a, b in zip(sol.tip + (sol.rotation,), fine.tip + (fine.rotation,))) < 1e-12
    # Free tip: the base moment balances the tip load, m0 = (p(L) x F)_z = x(L) F.
    assert sol.base_moment == pytest.approx(sol.tip[0] * 10.0, rel=1e-12)
    # for_arm reads the same material from the Arm.
    assert elastica.for_arm(_arm(1)).tip == pytest.approx(sol.tip, abs=1e-13)


def test_elastica_bad_inputs():
    with pytest.raises(ValueError, match="bending_stiffness must be finite and > 0"):
        elastica.cantilever(1.0, 0.0, 1.0, 1.0, (0.0, 1.0))
    with pytest.raises(ValueError, match="force must be a finite"):
        elastica.cantilever(1.0, 1.0, 1.0, 1.0, (0.0, 1.0, 0.0))
    with pytest.raises(ValueError, match="tip_force must lie in the base x-y plane"):
        elastica.for_arm(eqx.tree_at(lambda a: a.tip_force, _arm(1), jnp.array([0.0, 1.0, 1.0])))


@pytest.mark.slow
def test_pcs_converges_to_the_elastica_at_second_order():
    ref = elastica.for_arm(_arm(1))
    errors = []
    for N in (1, 2, 4):
        arm = _arm(N)
        x, y, _ = _tip(arm, ss.equilibrium(arm))
        errors.append(math.hypot(x - ref.tip[0], y - ref.tip[1]))
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    # Measured (docs/model.md): |dp| = 0.298, 0.0729, 0.0179 m; orders 2.03, 2.02.
    assert all(abs(p - 2.0) < 0.1 for p in orders), orders
    assert errors[-1] < 0.02 * LENGTH
