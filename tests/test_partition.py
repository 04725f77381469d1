"""Fast/slow partition: index sets, block algebra, eps, and clear errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as S
from soro_spt.partition import Partition, blocks, merge, perturbation_ratio, split


def test_proximal_index_sets():
    p = Partition.proximal(5, 3)
    assert p.fast == (0, 1, 2) and p.slow == (3, 4)
    assert p.num_fast == 3 and p.num_slow == 2 and p.dof == 30
    assert p.fast_index.tolist() == list(range(18))
    assert p.slow_index.tolist() == list(range(18, 30))


def test_split_merge_roundtrip_non_contiguous():
    p = Partition(4, fast=[3, 0], slow=(2, 1))
    assert p.fast == (0, 3) and p.slow == (1, 2)  # stored sorted
    x = jnp.arange(2 * 24.0).reshape(2, 24)  # batch axis in front
    x_f, x_s = split(p, x)
    assert x_f.shape == (2, 12) and x_s.shape == (2, 12)
    np.testing.assert_array_equal(x_f[0, :6], x[0, :6])
    np.testing.assert_array_equal(x_f[0, 6:], x[0, 18:])
    np.testing.assert_array_equal(merge(p, x_f, x_s), x)


def test_blocks_and_eps_against_explicit_matrices():
    arm = S.paper_arm(4, quadrature_points=2)
    p = Partition(4, fast=(1, 2), slow=(0, 3))
    q = S.rest_strain(arm) + 0.1 * jax.random.normal(jax.random.PRNGKey(0), (24,))
    M = jax.jit(S.mass_matrix)(arm, q)
    b = blocks(p, M)
    # Reassemble in the (fast, slow) order and compare with a permutation of M.
    perm = np.concatenate([p.fast_index, p.slow_index])
    Mperm = np.asarray(M)[np.ix_(perm, perm)]
    np.testing.assert_array_equal(np.block([[b.H_f, b.H_fs], [b.H_sf, b.H_s]]), Mperm)
    np.testing.assert_allclose(b.H_fs, b.H_sf.T, rtol=0, atol=1e-14)
    Mc = np.zeros_like(Mperm)
    Mc[:12, :12] = b.H_f
    eps = np.linalg.norm(Mperm - Mc, "fro") / np.linalg.norm(Mc, "fro")
    np.testing.assert_allclose(perturbation_ratio(p, M), eps, rtol=1e-13)


def test_eps_grows_when_pieces_move_to_the_slow_set():
    """More slow (perturbation) mass and less core mass: ``eps`` increases."""
    arm = S.paper_arm(6, quadrature_points=2)
    M = jax.jit(S.mass_matrix)(arm, S.rest_strain(arm))
    eps = [float(perturbation_ratio(Partition.proximal(6, k), M)) for k in (5, 4, 3, 2)]
    assert all(a < b for a, b in zip(eps, eps[1:])), eps


@pytest.mark.parametrize("fast, slow, match", [
    ((0, 1), (1, 2), "both fast and slow"),
    ((0,), (2,), "neither fast nor slow"),
    ((), (0, 1, 2), "at least one piece"),
    ((0, 1, 2), (), "at least one piece"),
    ((0, 0), (1, 2), "more than once"),
    ((0, 3), (1, 2), "must lie in 0..2"),
    ((0, 1.0), (2,), "integer piece indices"),
    (5, (2,), "sequence of piece indices"),
])
def test_bad_partitions(fast, slow, match):
    with pytest.raises(ValueError, match=match):
        Partition(3, fast, slow)


def test_bad_proximal_and_shapes():
    with pytest.raises(ValueError, match="num_fast must be in 1..3"):
        Partition.proximal(4, 4)
    with pytest.raises(ValueError, match="num_pieces must be an integer >= 2"):
        Partition(1, (0,), ())
    p = Partition.proximal(3, 2)
    with pytest.raises(ValueError, match=r"M must have shape \(18, 18\)"):
        blocks(p, jnp.eye(12))
    with pytest.raises(ValueError, match="last dimension 18"):
        split(p, jnp.zeros(12))
    with pytest.raises(ValueError, match="last dimensions 12 and 6"):
        merge(p, jnp.zeros(6), jnp.zeros(6))
    with pytest.raises(ValueError, match="Partition has 3 pieces but the arm has 4"):
        p.check_arm(S.paper_arm(4))
