"""Arm parameters: validation messages, presets, derived quantities that follow the leaves."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt.arm import PAPER_BASE_ROTATION


@pytest.mark.parametrize("field, value, match", [
    ("num_pieces", 0, r"num_pieces must be an integer >= 1, got 0"),
    ("num_pieces", -2, r"num_pieces must be an integer >= 1"),
    ("num_pieces", 2.0, r"num_pieces must be an integer"),
    ("piece_length", 0.0, r"piece_length must be > 0, got 0.0"),
    ("piece_length", -0.1, r"piece_length must be > 0"),
    ("piece_length", jnp.array([0.2, -0.2, 0.2, 0.2, 0.2, 0.2]), r"piece_length must be > 0"),
    ("piece_length", jnp.array([0.2, 0.2]), r"piece_length must be a scalar or have shape \(6,\)"),
    ("radius", 0.0, r"radius must be > 0"),
    ("radius", -0.1, r"radius must be > 0"),
    ("young", 0.0, r"young must be > 0"),
    ("young", -1e5, r"young must be > 0"),
    ("density", 0.0, r"density must be > 0"),
    ("density", -1.0, r"density must be > 0"),
    ("poisson", 0.5, r"poisson must be in \(-1, 0.5\), got 0.5"),
    ("poisson", -1.0, r"poisson must be in \(-1, 0.5\)"),
    ("poisson", 0.7, r"poisson must be in \(-1, 0.5\)"),
    ("viscosity", -1.0, r"viscosity must be >= 0"),
    ("fluid_density", -1.0, r"fluid_density must be >= 0"),
    ("drag_normal", -0.1, r"drag_normal must be >= 0"),
    ("young", float("nan"), r"young must be finite"),
    ("gravity", (0.0, -9.81), r"gravity must have shape \(3,\)"),
    ("tip_force", (0.0, 1.0, float("inf")), r"tip_force must be finite"),
    ("base_rotation", 2 * np.eye(3), r"base_rotation must be a rotation matrix"),
    ("base_rotation", np.diag([1.0, 1.0, -1.0]), r"base_rotation must be a rotation matrix"),
    ("base_rotation", [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
     r"base_rotation must be a rotation matrix"),
    ("base_rotation", np.eye(2), r"base_rotation must have shape \(3, 3\)"),
    ("quadrature_points", 0, r"quadrature_points must be an integer >= 1"),
])
def test_bad_parameters_raise_naming_the_argument(field, value, match):
    params = dict(num_pieces=6, piece_length=0.2, radius=0.1, young=110e3, poisson=0.45,
                  viscosity=3e3, density=2000.0)
    params[field] = value
    with pytest.raises(ValueError, match=match):
        ss.Arm(**params)


@pytest.mark.parametrize("preset", [ss.paper_arm, ss.dcm_arm])
@pytest.mark.parametrize("n", [0, -2, 2.5])
def test_presets_refuse_bad_piece_counts(preset, n):
    with pytest.raises(ValueError, match=r"num_pieces must be an integer >= 1"):
        preset(n)


def test_bad_state_shapes_raise_naming_the_argument():
    # Checked while tracing, before any computation (u only after M and s are built,
    # so these run under jit: tracing is cheap, eager evaluation is not).
    jit = eqx.filter_jit
    arm = ss.paper_arm(2)
    good = ss.rest_strain(arm)
    with pytest.raises(ValueError, match=r"q must have shape \(12,\).*got shape \(6,\)"):
        jit(ss.tip_pose)(arm, good[:6])
    with pytest.raises(ValueError, match=r"q must have shape \(12,\).*got shape \(2, 6\)"):
        jit(ss.mass_matrix)(arm, good.reshape(2, 6))
    with pytest.raises(ValueError, match=r"q must have shape"):
        jit(ss.backbone)(arm, good[:-1])
    with pytest.raises(ValueError, match=r"qd must have shape \(12,\)"):
        jit(ss.forward_dynamics)(arm, good, jnp.zeros(18))
    with pytest.raises(ValueError, match=r"qd must have shape \(12,\)"):
        jit(ss.noncontrol_forces)(arm, good, jnp.zeros(13))
    with pytest.raises(ValueError, match=r"u must have shape \(12,\)"):
        jit(ss.forward_dynamics)(arm, good, jnp.zeros(12), jnp.zeros(6))
    with pytest.raises(ValueError, match=r"qd must have shape"):
        jit(ss.energy)(arm, good, jnp.zeros(6))
    with pytest.raises(ValueError, match=r"points_per_piece must be an integer >= 1"):
        ss.backbone(arm, good, points_per_piece=0)


def test_paper_and_dcm_presets():
    for N in (1, 3, 6):
        paper = ss.paper_arm(N)
        assert paper.num_pieces == N and paper.dof == 6 * N
        np.testing.assert_allclose(paper.length, 2.0, rtol=1e-15)
        np.testing.assert_allclose(ss.dcm_arm(N).length, 0.2 * N, rtol=1e-15)
    paper, dcm = ss.paper_arm(6), ss.dcm_arm(6)
    for arm in (paper, dcm):
        for field, value in (("radius", 0.1), ("young", 110e3), ("poisson", 0.45),
                             ("viscosity", 3e3), ("density", 2000.0), ("fluid_density", 997.0),
                             ("drag_normal", 0.82), ("drag_tangent", 0.0), ("added_mass", 0.0)):
            assert float(getattr(arm, field)) == value, field
        np.testing.assert_array_equal(arm.base_rotation, np.array(PAPER_BASE_ROTATION))
        np.testing.assert_array_equal(arm.tip_force, [0.0, 10.0, 0.0])
    np.testing.assert_array_equal(paper.gravity, [-9.81, 0.0, 0.0])
    np.testing.assert_array_equal(dcm.gravity, [0.0, 0.0, 0.0])
    # World -x gravity is base +y through R_r: the same direction as the tip load.
    np.testing.assert_allclose(paper.gravity_base, [0.0, 9.81, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(ss.rest_strain(paper), np.tile([0, 0, 0, 1.0, 0, 0], 6))


def test_section_and_material_formulas():
    arm = ss.paper_arm(2, added_mass=1.0)
    r, E, nu, rho, rho_f, eta = 0.1, 110e3, 0.45, 2000.0, 997.0, 3e3
    A, J, I = np.pi * r**2, np.pi * r**4 / 4, np.pi * r**4 / 2
    G = E / (2 * (1 + nu))
    rel = dict(rtol=1e-15, atol=0)
    np.testing.assert_allclose(arm.inertia_diag,
                               [rho * I, rho * J, rho * J, rho * A, (rho + rho_f) * A,
                                (rho + rho_f) * A], **rel)
    np.testing.assert_allclose(arm.stiffness, np.tile([G * I, E * J, E * J, E * A, G * A, G * A], 2),
                               **rel)
    np.testing.assert_allclose(arm.damping, eta * np.tile([I, 3 * J, 3 * J, 3 * A, A, A], 2), **rel)
    np.testing.assert_allclose(arm.net_weight_density, (rho - rho_f) * A, **rel)


def test_derived_quantities_follow_the_leaves():
    """After eqx.tree_at the stiffness changes, and its gradient w.r.t. E is not zero."""
    arm = ss.paper_arm(2)
    stiffer = eqx.tree_at(lambda a: a.young, arm, 2 * arm.young)
    np.testing.assert_allclose(stiffer.stiffness, 2 * arm.stiffness, rtol=1e-15)
    dK = jax.grad(lambda E: jnp.sum(eqx.tree_at(lambda a: a.young, arm, E).stiffness))(arm.young)
    np.testing.assert_allclose(dK, jnp.sum(arm.stiffness) / arm.young, rtol=1e-14)


def test_variable_piece_lengths():
    arm = ss.paper_arm(3, piece_length=jnp.array([0.5, 0.7, 0.8]))
    np.testing.assert_allclose(arm.lengths, [0.5, 0.7, 0.8])
    np.testing.assert_allclose(arm.stiffness.reshape(3, 6)[:, 1], arm.young * arm.second_moment
                               * jnp.array([0.5, 0.7, 0.8]), rtol=1e-15)
    tip = eqx.filter_jit(ss.tip_pose)(arm, ss.rest_strain(arm))
    np.testing.assert_allclose(tip[:3, 3], [2.0, 0.0, 0.0], rtol=0, atol=1e-15)
