"""Dynamics against an independent Lagrangian derivation and closed forms.

The oracle (soro_spt/oracles/lagrangian.py) shares nothing with soro_spt but the
parameter fields: poses are products of matrix exponentials at the Gauss
points, body twists are ``vee(g^{-1} dg/dt)`` with ``dg/dt`` a jvp of the pose,
``T = 1/2 sum w eta^T Ma eta``, and forces are gradients of MODEL.md's
potentials (drag: its integral formula). Both use the same Gauss-Legendre
nodes, so they must agree to round-off: tolerances are a few hundred ulps of
the largest entry (relative 1e-12 for M, forces; qdd picks up cond(M) ~ 1e4).
A missing or wrong term shows up at >= 1e-6 (float32 quadrature nodes: 5e-8).
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import soro_spt as ss
from soro_spt.oracles import lagrangian as oracle
from soro_spt.oracles import dynamics_terms

# Three unequal pieces (non-adjacent coupling), every force on: gravity + buoyancy
# along a direction with all three base components, tangential drag, added mass, tip
# load. Variants are made with eqx.tree_at and array leaves, so nothing recompiles.
ARM = ss.paper_arm(3, piece_length=jnp.array([0.5, 0.7, 0.8]), gravity=(-9.81, 1.0, 2.0),
                   drag_tangent=0.3, added_mass=0.5, tip_force=(1.0, 10.0, -3.0))
RULE = oracle.gauss(ARM.quadrature_points)
CASES = dict(max_examples=6, deadline=None)
STATES = st.tuples(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 1e-7, 0.3, 1.5]))


def random_state(arm, seed, bend):
    """Every piece bent by ``bend`` rad about a random axis, 10 % shear/stretch, random rates.

    ``bend = 0`` is the straight rod (strain exactly ``xi*``) with random rates.
    """
    rng = np.random.default_rng(seed)
    N = arm.num_pieces
    u = rng.normal(size=(N, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    k = bend * u / np.asarray(arm.lengths)[:, None]
    e = np.array([1.0, 0.0, 0.0]) + (bend > 0) * rng.uniform(-0.1, 0.1, (N, 3))
    return jnp.asarray(np.concatenate([k, e], 1).reshape(-1)), jnp.asarray(rng.normal(size=6 * N))


@eqx.filter_jit
def _code(arm, q, qd):
    terms = dynamics_terms(arm, q, qd)
    _, Mdot = jax.jvp(lambda q: ss.mass_matrix(arm, q), (q,), (qd,))
    return dict(M=ss.mass_matrix(arm, q), s=ss.noncontrol_forces(arm, q, qd), terms=terms,
                Mdot=Mdot, s_static=ss.noncontrol_forces(arm, q, jnp.zeros_like(qd)),
                T=ss.kinetic_energy(arm, q, qd), V=ss.potential_energy(arm, q),
                gradV=jax.grad(ss.potential_energy, argnums=1)(arm, q))


@eqx.filter_jit
def _oracle(arm, q, qd):
    el, grav, tip = oracle.potential_gradients(arm, q, RULE)
    return dict(M=oracle.mass_matrix(arm, q, RULE), coriolis=oracle.coriolis(arm, q, qd, RULE),
                dV_el=el, dV_g=grav, dV_tip=tip, drag=oracle.drag_force(arm, q, qd, RULE),
                s=oracle.generalised_forces(arm, q, qd, RULE),
                T=oracle.kinetic_energy(arm, q, qd, RULE), V=oracle.potential_energy(arm, q, RULE))


@functools.lru_cache(maxsize=64)
def evaluate(seed, bend):
    q, qd = random_state(ARM, seed, bend)
    return q, qd, _code(ARM, q, qd), _oracle(ARM, q, qd)


def close(a, b, rel, scale=None):
    """``max |a - b| <= rel * max |b|`` (or ``rel * scale``)."""
    scale = float(jnp.max(jnp.abs(b))) if scale is None else scale
    err = float(jnp.max(jnp.abs(a - b)))
    assert err <= rel * scale, f"max error {err:.3e} > {rel:.0e} x {scale:.3e}"


@settings(**CASES)
@given(STATES)
@pytest.mark.slow
def test_mass_matrix_is_spd_and_the_hessian_of_kinetic_energy(state):
    q, qd, code, orc = evaluate(*state)
    M = code["M"]
    close(M, M.T, 1e-15, float(jnp.max(jnp.abs(M))))  # assembled symmetric by construction
    assert float(jnp.linalg.eigvalsh(M)[0]) > 0
    close(M, orc["M"], 1e-12)
    close(code["terms"].M, orc["M"], 1e-12)
    np.testing.assert_allclose(code["T"], orc["T"], rtol=1e-12)
    np.testing.assert_allclose(code["T"], 0.5 * qd @ orc["M"] @ qd, rtol=1e-12)


@settings(**CASES)
@given(STATES)
@pytest.mark.slow
def test_coriolis_is_the_euler_lagrange_vector(state):
    q, qd, code, orc = evaluate(*state)
    t = code["terms"]
    close((t.C1 + t.C2) @ qd, orc["coriolis"], 1e-12)


@settings(**CASES)
@given(STATES)
def test_fast_path_equals_matrix_form_and_oracle(state):
    q, qd, code, orc = evaluate(*state)
    close(code["s"], code["terms"].s, 1e-12)
    close(code["s"], orc["s"], 1e-12)
    # qdd = M^{-1} s (forward_dynamics is checked against solve(M, s) in test_transforms):
    # round-off of s and M amplified by cond(M) ~ 1e4.
    close(jnp.linalg.solve(code["M"], code["s"]), jnp.linalg.solve(orc["M"], orc["s"]), 1e-10)


@settings(**CASES)
@given(STATES)
def test_mdot_minus_2c_is_skew(state):
    q, qd, code, _ = evaluate(*state)
    t = code["terms"]
    N = code["Mdot"] - 2 * (t.C1 + t.C2)
    close(N + N.T, jnp.zeros_like(N), 1e-12, float(jnp.max(jnp.abs(code["Mdot"]))))
    # and the skew part is not trivially zero (C is not just Mdot / 2)
    assert float(jnp.max(jnp.abs(N))) > 1e-3 * float(jnp.max(jnp.abs(code["Mdot"])))


@settings(**CASES)
@given(STATES)
def test_conservative_forces_are_minus_gradients_of_potentials(state):
    q, qd, code, orc = evaluate(*state)
    t = code["terms"]
    close(t.gravity, -orc["dV_g"], 1e-12)
    close(t.tip, -orc["dV_tip"], 1e-12)
    close(-t.K @ (q - ss.rest_strain(ARM)), -orc["dV_el"], 1e-13)
    total = orc["dV_el"] + orc["dV_g"] + orc["dV_tip"]
    close(code["s_static"], -total, 1e-12)
    close(code["gradV"], total, 1e-12)
    np.testing.assert_allclose(code["V"], orc["V"], rtol=1e-12)


@settings(**CASES)
@given(STATES)
def test_drag_is_dissipative_and_matches_the_formula(state):
    q, qd, code, orc = evaluate(*state)
    D = code["terms"].D
    assert float(qd @ D @ qd) >= 0
    assert float(jnp.linalg.eigvalsh(0.5 * (D + D.T))[0]) >= -1e-12 * float(jnp.max(jnp.abs(D)))
    close(-D @ qd, orc["drag"], 1e-12)
    # The fast path never forms D: its drag is the difference with drag switched off.
    dry = eqx.tree_at(lambda a: (a.drag_normal, a.drag_tangent), ARM,
                      (0 * ARM.drag_normal, 0 * ARM.drag_tangent))
    close(code["s"] - _code(dry, q, qd)["s"], orc["drag"], 1e-11, float(jnp.max(jnp.abs(code["s"]))))


def test_drag_is_quadratic_in_linear_velocity_only():
    """Scaling qd by c scales the drag by c |c| (|v| v); pure rotation of piece 1 about x: none."""
    q, qd = random_state(ARM, 7, 0.3)
    f = lambda v: -_code(ARM, q, v)["terms"].D @ v  # noqa: E731
    close(f(-2.0 * qd), -4.0 * f(qd), 1e-12)
    straight = ss.rest_strain(ARM)
    twist_only = jnp.zeros(ARM.dof).at[0].set(1.0)  # torsion rate: points on the axis do not move
    assert float(jnp.max(jnp.abs(_code(ARM, straight, twist_only)["terms"].D))) == 0.0


# ---- a single straight piece in closed form ----
def test_straight_piece_closed_forms():
    """One piece at ``xi*``: eta(x) = [x kd; x ed - x^2/2 e1 x kd] gives M, Q_g, Q_tip by hand."""
    l = 0.8
    arm = ss.Arm(num_pieces=1, piece_length=l, radius=0.1, young=110e3, poisson=0.45,
                 viscosity=0.0, density=2000.0, fluid_density=997.0, added_mass=0.5,
                 gravity=(-9.81, 1.0, 2.0), base_rotation=((0.0, -1.0, 0.0), (1.0, 0.0, 0.0),
                                                           (0.0, 0.0, 1.0)),
                 tip_force=(1.0, 10.0, -3.0))
    r, rho, rho_f = 0.1, 2000.0, 997.0
    A, J, I = np.pi * r**2, np.pi * r**4 / 4, np.pi * r**4 / 2
    m = [rho * I, rho * J, rho * J, rho * A, (rho + 0.5 * rho_f) * A, (rho + 0.5 * rho_f) * A]
    M = np.diag([m[0] * l**3 / 3, m[1] * l**3 / 3 + m[5] * l**5 / 20,
                 m[2] * l**3 / 3 + m[4] * l**5 / 20, m[3] * l**3 / 3, m[4] * l**3 / 3,
                 m[5] * l**3 / 3])
    M[2, 4] = M[4, 2] = m[4] * l**4 / 8   # bending rate kz <-> shear rate ey (v_y)
    M[1, 5] = M[5, 1] = -m[5] * l**4 / 8  # bending rate ky <-> shear rate ez (v_z)
    q = ss.rest_strain(arm)
    qd = jnp.zeros(6)
    t = eqx.filter_jit(dynamics_terms)(arm, q, qd)
    close(t.M, M, 1e-14)
    gb = np.array([1.0, 9.81, 2.0])  # R_r^T g, by hand
    w = (rho - rho_f) * A
    Qg = w * np.array([0.0, -gb[2] * l**3 / 6, gb[1] * l**3 / 6, *(gb * l**2 / 2)])
    close(t.gravity, Qg, 1e-14)
    f = np.array([1.0, 10.0, -3.0])
    Qtip = np.array([0.0, -f[2] * l**2 / 2, f[1] * l**2 / 2, *(f * l)])
    close(t.tip, Qtip, 1e-14)
    close(t.s, Qg + Qtip, 1e-14)  # = noncontrol_forces (test_fast_path_equals_matrix_form...)


def test_elastic_and_viscous_forces_closed_form():
    """Loads off: s(q, 0) = -l Sigma (q - q*) and s(q, qd) - s(q, 0) + (C1 + C2) qd = -Y qd."""
    zero = 0 * ARM.gravity
    arm = eqx.tree_at(lambda a: (a.gravity, a.tip_force, a.drag_normal, a.drag_tangent), ARM,
                      (zero, zero, 0 * ARM.drag_normal, 0 * ARM.drag_tangent))
    l = np.array([0.5, 0.7, 0.8])
    A, J, I = np.pi * 0.01, np.pi * 1e-4 / 4, np.pi * 1e-4 / 2
    E = 110e3
    G = E / 2.9
    sigma = np.array([G * I, E * J, E * J, E * A, G * A, G * A])
    y = 3e3 * np.array([I, 3 * J, 3 * J, 3 * A, A, A])
    q, qd = random_state(arm, 3, 1.0)
    dq = np.asarray(q - ss.rest_strain(arm)).reshape(3, 6)
    code = _code(arm, q, qd)
    close(code["s_static"], -(l[:, None] * sigma * dq).reshape(-1), 1e-14)
    t = code["terms"]
    viscous = code["s"] - code["s_static"] + (t.C1 + t.C2) @ qd
    close(viscous, -(l[:, None] * y * np.asarray(qd).reshape(3, 6)).reshape(-1), 1e-12,
          float(jnp.max(jnp.abs(code["s"]))))
