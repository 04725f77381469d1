"""Forward kinematics: constant-curvature arcs in closed form, and expm products."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import soro_spt as ss
from soro_spt.oracles import lagrangian as oracle

ARM = ss.paper_arm(3, piece_length=jnp.array([0.5, 0.7, 0.8]))


@eqx.filter_jit
def _kinematics(arm, q):
    return ss.tip_pose(arm, q), ss.backbone(arm, q, points_per_piece=4)


# Backbone: 4 points per piece, piece ends included (weights unused).
_oracle_poses = jax.jit(lambda q: oracle.poses(ARM, q, (np.arange(1, 5) / 4, np.zeros(4))))


def test_planar_arc_closed_form():
    """One piece, curvature kz and stretch ex: an arc of radius ex / kz (1 - cos written
    as 2 sin^2 so that the reference itself is accurate at kz = 1e-9)."""
    arm = ss.paper_arm(1, piece_length=0.9)
    for kz, ex in ((1e-9, 1.0), (0.5, 1.0), (2.0, 1.1), (-3.0, 0.9)):
        q = jnp.array([0.0, 0.0, kz, ex, 0.0, 0.0])
        tip, line = _kinematics(arm, q)
        a = kz * 0.9
        arc = ex / kz * np.array([np.sin(a), 2 * np.sin(a / 2) ** 2, 0.0])
        np.testing.assert_allclose(tip[:3, 3], arc, rtol=0, atol=1e-15)
        R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(tip[:3, :3], R, rtol=0, atol=1e-15)
        s = kz * 0.9 * np.arange(5) / 4
        arc = ex / kz * np.stack([np.sin(s), 2 * np.sin(s / 2) ** 2, 0 * s], 1)
        np.testing.assert_allclose(line, arc, rtol=0, atol=1e-15)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 1e-8, 1.0, 2.5]))
def test_tip_and_backbone_match_expm_products(seed, bend):
    rng = np.random.default_rng(seed)
    k = bend * rng.normal(size=(3, 3))
    e = np.array([1.0, 0.0, 0.0]) + 0.2 * rng.normal(size=(3, 3))
    q = jnp.asarray(np.concatenate([k, e], 1).reshape(-1))
    tip, line = _kinematics(ARM, q)
    g, g_tip = _oracle_poses(q)
    # Entries O(1); both are exact up to round-off of a few matrix products.
    np.testing.assert_allclose(tip, g_tip, rtol=0, atol=1e-13)
    np.testing.assert_allclose(line[1:], g[:, :3, 3], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(line[0], np.zeros(3))
    R = tip[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-14)
