r"""An independent Lagrangian oracle of the PCS model (tests and validation).

Nothing here uses ``soro_spt``'s closed-form exponential, tangent operator,
spatial Jacobians, recursions or quadrature module. The oracle only reads the
raw parameter fields of an :class:`soro_spt.Arm` and follows the model of docs/model.md literally:

- poses are products of matrix exponentials,
  ``g(X) = prod_{j<n} expm(l_j hat xi_j) expm(x hat xi_n)`` (a Taylor
  polynomial with scaling and squaring, checked against
  ``jax.scipy.linalg.expm``), at arbitrary quadrature nodes;
- body twists are ``eta(X) = vee(g^{-1} dg/dt)`` with ``dg/dt`` the
  forward-mode derivative of the pose along ``qd``;
- ``T = 1/2 sum_X w eta^T Ma eta``; ``M = d^2T/dqd^2``; the Coriolis vector is
  the Euler-Lagrange expression ``(d^2T/dqd dq) qd - dT/dq``;
- the elastic, gravity/buoyancy and tip-load forces are ``-dV/dq`` of the
  potentials of docs/model.md; drag is ``sum_X w J^T [0; f(v)]`` with the docs/model.md
  formula for ``f`` and ``J = d eta / d qd``.

Only forward-mode autodiff is used (cheapest to compile here). Costs O((N K)^2) per call:
a test oracle, not a simulator. Use float64 (``jax_enable_x64``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


# ---- quadrature rules on a piece, as fractions of its length ----
def gauss(points: int):
    """Gauss-Legendre nodes and weights on [0, 1] (``numpy.polynomial.legendre``)."""
    x, w = np.polynomial.legendre.leggauss(int(points))
    return 0.5 * (x + 1.0), 0.5 * w


def trapezoid(points: int):
    """Composite trapezoid rule with ``points`` equispaced nodes on [0, 1] (ends included)."""
    s = np.linspace(0.0, 1.0, int(points))
    w = np.full(int(points), 1.0 / (points - 1))
    w[[0, -1]] *= 0.5
    return s, w


# ---- SE(3) written out from docs/model.md, independently of soro_spt.lie ----
_SQUARINGS = 4
_TERMS = 18


def expm(a):
    """Matrix exponential by scaling and squaring of a Taylor polynomial.

    ``exp(a) = (sum_{k<=18} (a/16)^k / k!)^16``: truncation error
    ``< (|a|/16)^19 / 19!``, i.e. round-off level for ``|a| < 16`` (the strains
    of these tests have ``|x xi| < 5``). A fixed polynomial, unlike
    ``jax.scipy.linalg.expm`` (Pade with data-dependent squarings), so it is
    cheap to compile under nested forward-mode derivatives and reverse mode
    works too; ``tests/test_lie.py`` checks it against ``jax.scipy.linalg.expm``.
    """
    b = a / 2.0**_SQUARINGS
    eye = jnp.eye(a.shape[-1], dtype=a.dtype)
    # Horner, I + b/1 (I + b/2 (I + ...)); loops (not unrolled) keep compiles short.
    out = jax.lax.fori_loop(0, _TERMS, lambda i, o: eye + (b @ o) / (_TERMS - i), eye)
    return jax.lax.fori_loop(0, _SQUARINGS, lambda i, o: o @ o, out)


def _hat(xi):
    k, e = xi[:3], xi[3:]
    return jnp.array([
        [0.0, -k[2], k[1], e[0]],
        [k[2], 0.0, -k[0], e[1]],
        [-k[1], k[0], 0.0, e[2]],
        [0.0, 0.0, 0.0, 0.0],
    ])


def _vee(m):
    return jnp.stack([m[2, 1], m[0, 2], m[1, 0], m[0, 3], m[1, 3], m[2, 3]])


def _inverse(g):
    Rt = g[:3, :3].T
    top = jnp.concatenate([Rt, -(Rt @ g[:3, 3])[:, None]], 1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]])], 0)


# ---- material, from the raw fields ----
def _section(arm):
    r = arm.radius
    A, J, I = np.pi * r**2, np.pi * r**4 / 4, np.pi * r**4 / 2
    return A, J, I


def inertia(arm):
    """``Ma = rho diag(I, J, J, A, A, A)`` (+ ``Ca rho_f A`` on the transverse linear axes)."""
    A, J, I = _section(arm)
    rho = arm.density
    add = arm.added_mass * arm.fluid_density * A
    return jnp.stack([rho * I, rho * J, rho * J, rho * A, rho * A + add, rho * A + add])


def _lengths(arm):
    return jnp.broadcast_to(arm.piece_length, (arm.num_pieces,))


def points(arm, rule):
    """Piece index, local abscissa ``x`` and weight (m) of every node: (N K,) each."""
    s, w = rule
    n = np.repeat(np.arange(arm.num_pieces), len(s))
    l = _lengths(arm)[n]
    return n, jnp.asarray(np.tile(s, arm.num_pieces)) * l, jnp.asarray(np.tile(w, arm.num_pieces)) * l


def poses(arm, q, rule):
    """Poses at the nodes (N K, 4, 4) and the tip pose (4, 4), by ``expm`` products."""
    xi = q.reshape(arm.num_pieces, 6)
    l = _lengths(arm)
    n, x, _ = points(arm, rule)
    base = [jnp.eye(4)]
    for j in range(arm.num_pieces):  # oracle: a plain Python product is the clearest
        base.append(base[-1] @ expm(l[j] * _hat(xi[j])))
    G = jnp.stack(base)
    local = jax.vmap(lambda xi_, x_: expm(x_ * _hat(xi_)))(xi[n], x)
    return G[n] @ local, G[-1]


def body_twists(arm, q, qd, rule):
    """``eta(X) = vee(g^{-1} dg/dt)``, ``dg/dt = d/de g(q + e qd)``: (N K, 6)."""
    g, dg = jax.jvp(lambda q: poses(arm, q, rule)[0], (q,), (qd,))
    return jax.vmap(lambda g, dg: _vee(_inverse(g) @ dg))(g, dg)


def kinetic_energy(arm, q, qd, rule):
    """``T = 1/2 sum_X w eta^T Ma eta``."""
    _, _, w = points(arm, rule)
    eta = body_twists(arm, q, qd, rule)
    return 0.5 * jnp.sum(w * jnp.sum(inertia(arm) * eta * eta, -1))


def mass_matrix(arm, q, rule):
    """``M = d^2 T / d qd^2`` (T is quadratic in qd, so any qd gives it; 0 is used)."""
    T = lambda qd: kinetic_energy(arm, q, qd, rule)  # noqa: E731
    return jax.jacfwd(jax.jacfwd(T))(jnp.zeros_like(q))


def coriolis(arm, q, qd, rule):
    """Euler-Lagrange vector ``(d^2T/dqd dq) qd - dT/dq`` (= ``(C1 + C2) qd``)."""
    dT_dqd = lambda q: jax.jacfwd(lambda v: kinetic_energy(arm, q, v, rule))(qd)  # noqa: E731
    dT_dq = jax.jacfwd(lambda q: kinetic_energy(arm, q, qd, rule))(q)
    return jax.jvp(dT_dqd, (q,), (qd,))[1] - dT_dq


def reference(arm):
    return jnp.tile(jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), arm.num_pieces)


def potential_energies(arm, q, rule):
    """``(V_elastic, V_gravity, V_tip)`` (docs/model.md)."""
    A, J, I = _section(arm)
    E = arm.young
    G = E / (2 * (1 + arm.poisson))
    sigma = jnp.stack([G * I, E * J, E * J, E * A, G * A, G * A])
    dq = (q - reference(arm)).reshape(arm.num_pieces, 6)
    elastic = 0.5 * jnp.sum(_lengths(arm)[:, None] * sigma * dq * dq)
    g, tip = poses(arm, q, rule)
    _, _, w = points(arm, rule)
    g_base = arm.base_rotation.T @ arm.gravity
    gravity = -(arm.density - arm.fluid_density) * A * jnp.sum(w * (g[:, :3, 3] @ g_base))
    return elastic, gravity, -arm.tip_force @ tip[:3, 3]


def potential_energy(arm, q, rule):
    return sum(potential_energies(arm, q, rule))


def potential_gradients(arm, q, rule):
    """``dV/dq`` of each potential ``(elastic, gravity, tip)``, (6N,) each."""
    return tuple(jax.jacfwd(lambda q, i=i: potential_energies(arm, q, rule)[i])(q)
                 for i in range(3))


def drag_force(arm, q, qd, rule):
    """``-D qd = sum_X w J^T [0; f]``, ``f = -1/2 rho_f |v| diag(Ct pi d, Cd d, Cd d) v``."""
    _, _, w = points(arm, rule)
    eta = body_twists(arm, q, qd, rule)
    J = jax.jacfwd(lambda v: body_twists(arm, q, v, rule))(qd)  # (P, 6, 6N), eta linear in qd
    v = eta[:, 3:]
    d = 2 * arm.radius
    c = 0.5 * arm.fluid_density * jnp.stack(
        [arm.drag_tangent * np.pi * d, arm.drag_normal * d, arm.drag_normal * d])
    f = -jnp.linalg.norm(v, axis=-1, keepdims=True) * c * v
    return jnp.einsum("p,pin,pi->n", w, J[:, 3:, :], f)


def viscous_force(arm, qd):
    """``-Y qd``, ``Y = l_n eta_v diag(I, 3J, 3J, 3A, A, A)`` per piece."""
    A, J, I = _section(arm)
    y = arm.viscosity * jnp.stack([I, 3 * J, 3 * J, 3 * A, A, A])
    return -(_lengths(arm)[:, None] * y * qd.reshape(arm.num_pieces, 6)).reshape(-1)


def generalised_forces(arm, q, qd, rule):
    """``s(q, qd)``: all non-control forces, from energies and the drag formula."""
    el, grav, tip = potential_gradients(arm, q, rule)
    return (-coriolis(arm, q, qd, rule) - el - grav - tip + viscous_force(arm, qd)
            + drag_force(arm, q, qd, rule))


def forward_dynamics(arm, q, qd, rule, u=None):
    """``qdd = M^{-1} (s + u)`` from the oracle's ``M`` and ``s``."""
    s = generalised_forces(arm, q, qd, rule)
    if u is not None:
        s = s + u
    return jnp.linalg.solve(mass_matrix(arm, q, rule), s)
