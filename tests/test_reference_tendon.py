"""The continuum tendon-rod reference (soro_spt.oracles.tendon_rod) against facts it must meet.

1. Closed form: no weight, no tip load, one tendon along the whole rod at a constant
   offset: uniform strain, an exact arc bending toward the tendon.
2. Equilibrium of free bodies ``[X, L]`` (rod and tendons), recomputed from the solved
   strains and positions alone, on both sides of piece boundaries and of a tendon's anchor.
3. Convergence in the integration tolerance under the paper arm's weight and tip load.
4. Zero tension: the plain Cosserat rod (the elastica reference; a planar shooting under
   weight, written here independently).

Every solve has 6 pieces and one tendon, so one compilation serves the file.
"""

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.optimize

import soro_spt
from soro_spt.oracles import elastica
from soro_spt.oracles import tendon_rod as tr

EX = np.array([1.0, 0.0, 0.0])


def _bounds(arm):
    return np.concatenate([[0.0], np.cumsum(np.asarray(arm.lengths))])


def _offset(tendon, arm, X, side):
    """``(d, d', present)`` of ``tendon`` at ``X`` (body frame, 3-vectors), on the piece of ``side``."""
    b = _bounds(arm)
    n = int(np.clip(np.searchsorted(b[1:-1], X, side=side), 0, arm.num_pieces - 1))
    if n > tendon.last:
        return np.zeros(3), np.zeros(3), False
    d = np.asarray(tendon.offset, dtype=float)
    if d.ndim == 1:
        start = end = d
    elif d.ndim == 2:
        start = end = d[n]
    else:
        start, end = d[n]
    length = b[n + 1] - b[n]
    s = (X - b[n]) / length
    return (np.r_[0.0, (1 - s) * start + s * end], np.r_[0.0, (end - start) / length], True)


def _total_wrench(arm, tendons, sample, k, side):
    """``(M, N)`` of rod + tendons at sample ``k``, from its strains (module docstring of tendon_rod)."""
    K = np.asarray(arm.stiffness_diag)
    xi, R, X = np.asarray(sample.strains[k]), np.asarray(sample.rotations[k]), float(sample.X[k])
    omega, nu = xi[:3], xi[3:]
    m_b, n_b = K[:3] * omega, K[3:] * (nu - EX)
    for t in tendons:
        d, dd, present = _offset(t, arm, X, side)
        if present:
            a = nu + np.cross(omega, d) + dd
            tangent = a / np.linalg.norm(a)
            m_b = m_b + t.tension * np.cross(d, tangent)
            n_b = n_b + t.tension * tangent
    return R @ m_b, R @ n_b


def _gauss_per_interval(arm, per_piece, nodes):
    """Gauss-Legendre nodes and weights on every shooting interval."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    b = _bounds(arm)
    Xs, Ws = [], []
    for n in range(arm.num_pieces):
        edges = np.linspace(b[n], b[n + 1], per_piece + 1)
        for lo, hi in zip(edges[:-1], edges[1:]):
            Xs.append(0.5 * (lo + hi) + 0.5 * (hi - lo) * x)
            Ws.append(0.5 * (hi - lo) * w)
    return np.concatenate(Xs), np.concatenate(Ws)


@pytest.fixture(scope="module")
def heavy():
    """The paper arm (weight, 10 N tip load) with a 5 N tendon at +y 0.08 m ending with piece 2."""
    arm = soro_spt.paper_arm(6)
    tendons = [tr.Tendon(offset=(0.08, 0.0), last=2, tension=5.0)]
    return arm, tendons, tr.tendon_rod_statics(arm, tendons)


def test_closed_form_arc_and_its_sign():
    arm = soro_spt.paper_arm(6, gravity=(0.0, 0.0, 0.0), tip_force=(0.0, 0.0, 0.0))
    K = np.asarray(arm.stiffness_diag)
    EJ, EA, L = K[1], K[3], float(arm.length)
    for d, T, form in (((0.06, 0.0), 10.0, "constant"), ((0.05, -0.03), 40.0, "per piece"),
                       ((-0.02, 0.07), 25.0, "linear")):
        offset = {"constant": np.array(d), "per piece": np.tile(d, (6, 1)),
                  "linear": np.tile(d, (6, 2, 1))}[form]
        sol = tr.tendon_rod_statics(arm, [tr.Tendon(offset, 5, T)])
        d3 = np.r_[0.0, d]
        omega = T * np.cross(EX, d3) / EJ
        xi = np.r_[omega, 1 - T / EA, 0.0, 0.0]
        scale = np.max(np.abs(xi))
        assert np.max(np.abs(np.asarray(sol.strains) - xi)) < 1e-10 * scale, form
        assert np.max(np.abs(np.asarray(sol.piece_strains) - xi)) < 1e-10 * scale, form
        kappa = np.linalg.norm(omega)
        assert kappa == pytest.approx(T * np.linalg.norm(d3) / EJ, rel=1e-14)
        tip = xi[3] * (math.sin(kappa * L) / kappa * EX
                       + (1 - math.cos(kappa * L)) / kappa * d3 / np.linalg.norm(d3))
        np.testing.assert_allclose(np.asarray(sol.tip_position), tip, rtol=0, atol=1e-10 * L)
        # the tip moves toward the tendon (a tendon at +y bends the arm to +y)
        assert np.dot(np.asarray(sol.tip_position)[1:], d) > 0
        # no load outside the rod: the total wrench vanishes everywhere
        assert np.max(np.abs(np.asarray(sol.wrench))) < 1e-9 * T
    assert float(sol.residual) < 1e-9


def _check_free_bodies(arm, tendons, sol, cuts, per_piece=4, nodes=8):
    """The total wrench at each cut, both sides, against the loads on ``[X, L]``."""
    L = float(arm.length)
    F = np.asarray(arm.tip_force)
    w = float(arm.net_weight_density) * np.asarray(arm.gravity_base)
    force_scale = np.linalg.norm(F) + L * np.linalg.norm(w)
    Xg, Wg = _gauss_per_interval(arm, per_piece, nodes)
    pg = np.asarray(tr.sample(sol, Xg).positions)
    p_tip = np.asarray(sol.tip_position)
    errors = []
    for side in ("left", "right"):
        s = tr.sample(sol, cuts, side=side)
        for k, X in enumerate(cuts):
            M, N = _total_wrench(arm, tendons, s, k, side)
            p = np.asarray(s.positions[k])
            on = Xg >= X  # the cuts are shooting-interval joints: whole intervals
            M_expected = np.cross(p_tip - p, F) + np.cross(
                np.sum(Wg[on, None] * (pg[on] - p), 0), w)
            N_expected = F + (L - X) * w
            errors.append((np.max(np.abs(N - N_expected)) / force_scale,
                           np.max(np.abs(M - M_expected)) / (force_scale * L)))
    return np.max(np.array(errors), 0)


def test_free_body_equilibrium_across_an_anchor(heavy):
    arm, tendons, sol = heavy
    b = _bounds(arm)
    cuts = np.r_[b[:-1], b[3] - 1 / 12, b[3] + 1 / 12]  # X_3: the anchor
    force_err, moment_err = _check_free_bodies(arm, tendons, sol, cuts)
    assert force_err < 1e-12 and moment_err < 1e-11, (force_err, moment_err)
    # the anchor's point load: the rod's own force jumps by T R t (t from the left side)
    K = np.asarray(arm.stiffness_diag)
    left, right = tr.sample(sol, b[3:4], side="left"), tr.sample(sol, b[3:4], side="right")
    n_rod = [np.asarray(s.rotations[0]) @ (K[3:] * (np.asarray(s.strains[0, 3:]) - EX))
             for s in (left, right)]
    xi = np.asarray(left.strains[0])
    d, dd, _ = _offset(tendons[0], arm, b[3], "left")
    a = xi[3:] + np.cross(xi[:3], d) + dd
    pull = 5.0 * np.asarray(left.rotations[0]) @ (a / np.linalg.norm(a))
    np.testing.assert_allclose(n_rod[1] - n_rod[0], pull, rtol=0, atol=1e-9 * 5.0)
    # the piece means are the means of the profile (Gauss-Legendre on each interval)
    Xg, Wg = _gauss_per_interval(arm, 4, 8)
    xi_g = np.asarray(tr.strains_at(sol, Xg))
    piece = np.repeat(np.arange(6), 32)
    means = np.stack([np.sum(Wg[piece == n, None] * xi_g[piece == n], 0) for n in range(6)])
    means /= np.asarray(arm.lengths)[:, None]
    np.testing.assert_allclose(np.asarray(sol.piece_strains), means, rtol=0, atol=1e-10)


def test_free_body_equilibrium_3d_twisted_tendon():
    """A tendon wound a quarter turn per piece (linear chords, continuous offset) to piece 3:
    torsion, both bendings and both shears; 20 N under the full weight and tip load."""
    arm = soro_spt.paper_arm(6)
    angles = np.arange(5) * np.pi / 2
    ring = 0.07 * np.stack([np.cos(angles), np.sin(angles)], -1)
    tendon = tr.Tendon(offset=np.stack([ring[:-1], ring[1:]], 1), last=3, tension=20.0)
    sol = tr.tendon_rod_statics(arm, [tendon])
    assert np.max(np.abs(np.asarray(sol.strains)[:, [0, 1, 4, 5]])) > 1e-3  # truly 3-D
    b = _bounds(arm)
    force_err, moment_err = _check_free_bodies(arm, [tendon], sol, b[:-1])
    assert force_err < 1e-12 and moment_err < 1e-11, (force_err, moment_err)
    assert sol.matching < 1e-11 and sol.residual < 1e-9


def test_converges_in_the_tolerance(heavy):
    arm, tendons, fine = heavy
    coarse = tr.tendon_rod_statics(arm, tendons, rtol=1e-10, atol=1e-10)
    L = float(arm.length)
    assert np.max(np.abs(np.asarray(coarse.tip_position - fine.tip_position))) < 1e-8 * L
    ref = np.max(np.abs(np.asarray(fine.piece_strains)))
    assert np.max(np.abs(np.asarray(coarse.piece_strains - fine.piece_strains))) < 1e-8 * ref
    assert np.max(np.abs(np.asarray(coarse.strains - fine.strains))) < 1e-8 * ref
    assert fine.residual < 1e-9 and fine.matching < 1e-11
    # the arm hangs along the base +y (gravity and the tip load), bending toward +y at the base
    assert float(fine.tip_position[1]) > 2.0 and float(fine.piece_strains[0, 2]) > 1.0


def test_zero_tension_is_the_elastica():
    arm = soro_spt.paper_arm(6, gravity=(0.0, 0.0, 0.0), tip_force=(-3.0, 6.0, 0.0))
    sol = tr.tendon_rod_statics(arm, [tr.Tendon((0.05, 0.02), 3, 0.0)])
    ref = elastica.for_arm(arm)
    tip = np.asarray(sol.tip_position)
    np.testing.assert_allclose(tip[:2], ref.tip, rtol=0, atol=max(1e-9, 10 * ref.error))
    assert abs(tip[2]) < 1e-12
    R = np.asarray(sol.tip_rotation)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(ref.rotation, abs=max(1e-9, 10 * ref.error))
    assert float(sol.base_wrench[2]) == pytest.approx(ref.base_moment, abs=1e-8)


def _planar_heavy_rod(L, EJ, EA, GA, F, w):
    """Planar rod under the dead tip force ``F`` and weight ``w`` per length, by single
    shooting on the base moment (SciPy's DOP853): ``(x(L), y(L), m0)``."""
    def rhs(X, z):
        th, x, y, m = z
        Nx, Ny = F[0] + (L - X) * w[0], F[1] + (L - X) * w[1]
        c, s = math.cos(th), math.sin(th)
        e1, e2 = 1 + (c * Nx + s * Ny) / EA, (-s * Nx + c * Ny) / GA
        dx, dy = c * e1 - s * e2, s * e1 + c * e2
        return [m / EJ, dx, dy, -(dx * Ny - dy * Nx)]

    def shoot(m0):
        return scipy.integrate.solve_ivp(rhs, (0.0, L), [0.0, 0.0, 0.0, m0], method="DOP853",
                                         rtol=1e-13, atol=1e-13).y[:, -1]

    m0 = scipy.optimize.newton(lambda m0: shoot(m0)[3], L * F[1] + 0.5 * L**2 * w[1],
                               tol=1e-13, maxiter=100)
    z = shoot(m0)
    return z[1], z[2], m0


def test_zero_tension_is_the_plain_rod_under_weight():
    arm = soro_spt.paper_arm(6, gravity=(-0.5, 0.0, 0.0), tip_force=(-1.0, 2.0, 0.0))
    sol = tr.tendon_rod_statics(arm, [tr.Tendon((0.0, 0.08), 5, 0.0)])
    K = np.asarray(arm.stiffness_diag)
    w = float(arm.net_weight_density) * np.asarray(arm.gravity_base)
    x, y, m0 = _planar_heavy_rod(float(arm.length), K[1], K[3], K[4], np.asarray(arm.tip_force), w)
    tip = np.asarray(sol.tip_position)
    np.testing.assert_allclose(tip, [x, y, 0.0], rtol=0, atol=1e-9)
    assert float(sol.base_wrench[2]) == pytest.approx(m0, rel=1e-9)
