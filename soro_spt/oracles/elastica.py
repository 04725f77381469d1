r"""The planar Reissner elastica cantilever under a dead tip load, solved as a continuum.

Independent of the PCS code (it reads only raw ``Arm`` fields in :func:`for_arm`).
A rod of length ``L`` along the base ``x`` axis, clamped at ``X = 0`` (position 0,
rotation 0), loaded at ``X = L`` by a dead force ``F = (Fx, Fy)`` in the base
frame, no other loads. With ``theta(X)`` the section's rotation about ``z`` and
``R(theta)`` its rotation matrix, the internal force is ``F`` everywhere and the
internal moment is ``m(X) = m0 - (p(X) x F)_z`` (``m0`` the base moment). The
constitutive laws (the PCS conventions, docs/model.md) are

    m = E J theta',                       (bending, J = pi r^4 / 4)
    R^T F = [E A (ex - 1), G A ey],       (stretch and shear, A = pi r^2,
                                           G = E / (2 (1 + nu)), no correction factor)
    p' = R(theta) [ex, ey],

so the state ``z = (theta, x, y)`` obeys, in arc length ``X``,

    theta' = (m0 - (x Fy - y Fx)) / (E J),
    [x', y'] = R(theta) [1 + (R^T F)_x / (E A), (R^T F)_y / (G A)],

with ``z(0) = 0``. The free tip, ``m(L) = 0``, is the shooting condition
``g(m0) = m0 - (x(L) Fy - y(L) Fx) = 0``, solved by Newton's method on ``m0`` with
``g'(m0)`` from the variational equations integrated alongside (exact derivative
of the discrete map). Integration: classical RK4 with ``n``, ``2n`` and ``4n``
equal steps, each shooting problem solved to round-off, then two Richardson
extrapolations ``(16 z_2h - z_h) / 15`` (error ``O(h^5)``); the difference of the
two extrapolations is the reported error estimate.

:func:`inextensible_cantilever` is a second, separate reference for the
inextensible, unshearable limit with a perpendicular load (the classical
elastica), by quadrature of its first integral.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["ElasticaSolution", "cantilever", "for_arm", "inextensible_cantilever"]


class ElasticaSolution(NamedTuple):
    """Tip of the loaded cantilever (base frame).

    ``tip``: ``(x, y)`` (m); ``rotation``: ``theta(L)`` (rad); ``base_moment``: ``m0`` (N m);
    ``error``: estimated absolute error of ``tip`` and ``rotation`` (max over the three);
    ``steps``: RK4 steps of the finest grid.
    """

    tip: tuple[float, float]
    rotation: float
    base_moment: float
    error: float
    steps: int


def _shoot(m0, n, L, EJ, EA, GA, Fx, Fy):
    """RK4 with ``n`` steps of ``z = (theta, x, y)`` and its derivative ``dz/dm0``.

    Returns ``(z(L), dz(L)/dm0)``.
    """
    cos, sin = math.cos, math.sin

    def f(th, x, y, dth, dx, dy):
        c, s = cos(th), sin(th)
        nx, ny = c * Fx + s * Fy, -s * Fx + c * Fy  # R^T F
        ex, ey = 1.0 + nx / EA, ny / GA
        # Variations along m0: d(R^T F) = [ny, -nx] dth.
        dex, dey = ny * dth / EA, -nx * dth / GA
        return ((m0 - (x * Fy - y * Fx)) / EJ, c * ex - s * ey, s * ex + c * ey,
                (1.0 - (dx * Fy - dy * Fx)) / EJ,
                (-s * ex - c * ey) * dth + c * dex - s * dey,
                (c * ex - s * ey) * dth + s * dex + c * dey)

    h = L / n
    z = (0.0,) * 6
    for _ in range(n):
        k1 = f(*z)
        k2 = f(*(a + 0.5 * h * b for a, b in zip(z, k1)))
        k3 = f(*(a + 0.5 * h * b for a, b in zip(z, k2)))
        k4 = f(*(a + h * b for a, b in zip(z, k3)))
        z = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(z, k1, k2, k3, k4))
    return z[:3], z[3:]


def _solve_grid(n, L, EJ, EA, GA, Fx, Fy, m0, max_iter=50):
    """Newton on ``g(m0) = m0 - (x(L) Fy - y(L) Fx)`` for the ``n``-step RK4 map, halving
    the step while ``|g|`` does not decrease. Returns ``(theta_L, x_L, y_L, m0)``."""
    scale = math.hypot(Fx, Fy) * L

    def g(m0):
        (th, x, y), (dth, dx, dy) = _shoot(m0, n, L, EJ, EA, GA, Fx, Fy)
        return m0 - (x * Fy - y * Fx), 1.0 - (dx * Fy - dy * Fx), (th, x, y)

    r, dr, z = g(m0)
    for _ in range(max_iter):
        if abs(r) <= 1e-15 * scale:
            break
        step, t = -r / dr, 1.0
        while True:
            r_new, dr_new, z_new = g(m0 + t * step)
            if abs(r_new) < abs(r) or t < 1e-6:
                break
            t *= 0.5
        m0, r, dr, z = m0 + t * step, r_new, dr_new, z_new
        if abs(t * step) <= 1e-15 * max(abs(m0), scale):
            break
    else:
        raise RuntimeError(f"elastica shooting did not converge: |g(m0)| = {abs(r):.3e} N m")
    return (*z, m0)


def cantilever(length, bending_stiffness, axial_stiffness, shear_stiffness, force, steps=200):
    r"""Solve the Reissner cantilever (module docstring).

    ``length`` ``L`` (m), ``bending_stiffness`` ``E J`` (N m^2), ``axial_stiffness`` ``E A`` and
    ``shear_stiffness`` ``G A`` (N), ``force`` ``(Fx, Fy)`` (N, base frame); ``steps`` ``n`` is
    the coarsest of the three RK4 grids (``n``, ``2n``, ``4n``).

    **Returns:** :class:`ElasticaSolution`.
    """
    L, EJ, EA, GA = (float(v) for v in (length, bending_stiffness, axial_stiffness, shear_stiffness))
    for name, v in (("length", L), ("bending_stiffness", EJ), ("axial_stiffness", EA),
                    ("shear_stiffness", GA)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    F = np.asarray(force, dtype=float)
    if F.shape != (2,) or not np.all(np.isfinite(F)):
        raise ValueError(f"force must be a finite (Fx, Fy) pair, got {force!r}")
    if not (isinstance(steps, int) and steps >= 4):
        raise ValueError(f"steps must be an integer >= 4, got {steps!r}")
    Fx, Fy = float(F[0]), float(F[1])
    m0 = L * Fy  # the straight rod's base moment
    grids = []
    for n in (steps, 2 * steps, 4 * steps):
        sol = _solve_grid(n, L, EJ, EA, GA, Fx, Fy, m0)
        m0 = sol[3]
        grids.append(np.array(sol))
    z1, z2, z4 = grids
    r1, r2 = (16 * z2 - z1) / 15, (16 * z4 - z2) / 15
    err = float(np.max(np.abs(r2[:3] - r1[:3])))
    return ElasticaSolution(tip=(float(r2[1]), float(r2[2])), rotation=float(r2[0]),
                            base_moment=float(r2[3]), error=err, steps=4 * steps)


def for_arm(arm, steps=200):
    r"""The elastica of an ``Arm``'s material and length, loaded by its tip force.

    Computes ``E J``, ``E A``, ``G A`` from the raw fields ``young``, ``poisson``,
    ``radius`` and the total length; the load must lie in the base ``x``-``y`` plane
    and gravity must be off (the continuum problem here has no distributed load).
    """
    E, nu, r = float(arm.young), float(arm.poisson), float(arm.radius)
    L = float(np.sum(np.broadcast_to(np.asarray(arm.piece_length), (arm.num_pieces,))))
    f = np.asarray(arm.tip_force, dtype=float)
    if abs(f[2]) > 0:
        raise ValueError(f"arm.tip_force must lie in the base x-y plane, got {f.tolist()}")
    if np.any(np.asarray(arm.gravity) != 0):
        raise ValueError(f"arm.gravity must be off for the elastica, got {np.asarray(arm.gravity).tolist()}")
    A, J = math.pi * r**2, math.pi * r**4 / 4
    G = E / (2 * (1 + nu))
    return cantilever(L, E * J, E * A, G * A, f[:2], steps=steps)


def _gauss(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


def inextensible_cantilever(load, points=200):
    r"""Classical (inextensible, unshearable) elastica, perpendicular dead tip load.

    ``load`` ``a = F L^2 / (E J)``. With ``theta'' = -(F/EJ) cos theta``, ``theta'(L) = 0``,
    the first integral ``theta'^2 = 2 (F/EJ) (sin theta_L - sin theta)`` and the
    substitution ``u^2 = sin theta_L - sin theta`` give (lengths in units of ``L``)

        1 = sqrt(2/a) int_0^{sqrt(sin theta_L)} du / cos theta(u),
        x_L = sqrt(2 sin theta_L / a),   y_L = sqrt(2/a) int_0^{sqrt(sin theta_L)} sin theta(u) du / cos theta(u),

    smooth integrands for ``theta_L < pi/2``, by Gauss-Legendre with ``points`` nodes;
    ``theta_L`` by bisection on the first equation. **Returns:** ``(x_L, y_L, theta_L)``
    in units of ``L`` and rad.
    """
    a = float(load)
    if not (math.isfinite(a) and a > 0):
        raise ValueError(f"load must be finite and > 0, got {load!r}")
    x, w = _gauss(points)

    def integrals(theta_L):
        s_L = math.sin(theta_L)
        b = math.sqrt(s_L)
        u = 0.5 * b * (x + 1)
        s = s_L - u**2
        c = np.sqrt(1 - s**2)
        k = math.sqrt(2 / a) * 0.5 * b
        return k * np.sum(w / c), k * np.sum(w * s / c)

    lo, hi = 1e-12, math.pi / 2 - 1e-12
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if integrals(mid)[0] < 1:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-16:
            break
    theta_L = 0.5 * (lo + hi)
    return math.sqrt(2 * math.sin(theta_L) / a), integrals(theta_L)[1], theta_L
