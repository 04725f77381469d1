r"""Validation studies of the PCS core against independent references.

Quadrature convergence, the paper's trapezoid grids against the oracle
:mod:`soro_spt.oracles.lagrangian`, the small-load cantilever against Timoshenko, energy
drift under Dopri5, large deflection against the elastica :mod:`soro_spt.oracles.elastica`
(docs/model.md, "Validation"). Each study returns a JSON-ready ``dict``; each program it
runs is compiled once per argument structure and kept (:func:`programs` lists them).
"""

from __future__ import annotations

import functools
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import statics
from ..arm import DEFAULT_QUADRATURE_POINTS, paper_arm
from ..dynamics import mass_and_forces, solve_mass
from ..energies import kinetic_energy, potential_energy
from ..forward_inverse import forward_dynamics
from ..kinematics import tip_pose
from . import elastica, lagrangian as oracle
from .cases import bent_state, cantilever_arm, pcs_prediction, timoshenko

__all__ = ["REFERENCE_POINTS", "quadrature_study", "paper_claim", "solve_equilibrium",
           "paper_equilibrium", "cantilever_table", "large_deflection_table", "energy_drift",
           "programs"]

#: Gauss-Legendre points per piece of the converged reference.
REFERENCE_POINTS = 16


def _relative(a, ref):
    return float(jnp.max(jnp.abs(a - ref)) / jnp.max(jnp.abs(ref)))


@eqx.filter_jit
def _mass_and_accel(arm, q, qd):
    """``M`` and ``qdd = M^{-1} s`` (Cholesky) from one evaluation of the fast path."""
    M, s = mass_and_forces(arm, q, qd)
    return M, solve_mass(M, s)


def quadrature_study(num_pieces=3, bends=(0.5, 1.0, 2.0), points=tuple(range(1, 9)), seed=0,
                     equilibrium=False):
    """Relative errors of ``M`` and ``qdd`` per ``K`` against ``K = 16``.

    Parameters
    ----------
    num_pieces, bends, seed
        One case per bend (rad per piece): the ``num_pieces``-piece ``paper`` arm at
        :func:`soro_spt.oracles.cases.bent_state`.
    points : sequence of int
        The ``K`` compared with :data:`REFERENCE_POINTS`.
    equilibrium : bool
        Add a case at the 6-piece ``paper`` arm's static equilibrium with random rates
        ``qd ~ N(0, 0.5^2)`` (its first piece is bent by 1.47 rad, the others by < 0.1 rad).

    Returns
    -------
    dict
        ``points``, ``reference_points``, ``cases`` (labels), ``num_pieces`` (per case),
        and ``M`` and ``qdd``: per case label, the max-abs relative error per ``K``.
    """
    cases = [(f"bend {bend} rad", num_pieces, *bent_state(paper_arm(num_pieces), bend, seed))
             for bend in bends]
    if equilibrium:
        q = paper_equilibrium(6)[0]
        qd = 0.5 * jnp.asarray(np.random.default_rng(seed).normal(size=q.shape))
        cases.append(("paper equilibrium N=6", 6, q, qd))
    out = {"points": list(points), "reference_points": REFERENCE_POINTS,
           "cases": [c[0] for c in cases], "num_pieces": [c[1] for c in cases], "M": {}, "qdd": {}}
    for label, N, q, qd in cases:
        M_ref, a_ref = _mass_and_accel(paper_arm(N, quadrature_points=REFERENCE_POINTS), q, qd)
        errs = [(_relative(M, M_ref), _relative(a, a_ref))
                for M, a in (_mass_and_accel(paper_arm(N, quadrature_points=K), q, qd)
                             for K in points)]
        out["M"][label], out["qdd"][label] = [e[0] for e in errs], [e[1] for e in errs]
    return out


def paper_claim(num_pieces=3, bend=1.0, seed=0):
    """The paper's trapezoid grids against converged Gauss-Legendre, with the oracle.

    At the ``num_pieces``-piece ``paper`` arm's :func:`soro_spt.oracles.cases.bent_state`.

    Returns
    -------
    dict
        ``num_pieces``, ``bend_rad``, and per rule (``trapezoid_13``, ``trapezoid_41``: the
        oracle; ``gauss_K_code``: the fast path, default ``K``) the relative errors
        ``{"M": ..., "qdd": ...}`` against the oracle with :data:`REFERENCE_POINTS` points.
    """
    arm = paper_arm(num_pieces, quadrature_points=REFERENCE_POINTS)
    q, qd = bent_state(arm, bend, seed)
    M_ref, a_ref = _oracle(num_pieces, f"gauss_{REFERENCE_POINTS}")(q, qd)
    out = {"num_pieces": num_pieces, "bend_rad": bend}
    for name in ("trapezoid_13", "trapezoid_41"):
        M, a = _oracle(num_pieces, name)(q, qd)
        out[name] = {"M": _relative(M, M_ref), "qdd": _relative(a, a_ref)}
    K = DEFAULT_QUADRATURE_POINTS
    M, a = _mass_and_accel(paper_arm(num_pieces, quadrature_points=K), q, qd)
    out[f"gauss_{K}_code"] = {"M": _relative(M, M_ref), "qdd": _relative(a, a_ref)}
    return out


@functools.cache
def _oracle(num_pieces, rule):
    """Compiled oracle ``(q, qd) -> (M, qdd)``, ``paper`` arm, ``rule`` ``gauss_K``/``trapezoid_K``."""
    kind, K = rule.split("_")
    nodes = (oracle.gauss if kind == "gauss" else oracle.trapezoid)(int(K))
    arm = paper_arm(num_pieces, quadrature_points=REFERENCE_POINTS)
    return eqx.filter_jit(lambda q, qd: (oracle.mass_matrix(arm, q, nodes),
                                         oracle.forward_dynamics(arm, q, qd, nodes)))


@eqx.filter_jit
def _equilibrium_and_tip(arm):
    q, info = statics.equilibrium(arm, throw=False, return_info=True)
    return q, info, tip_pose(arm, q)


def solve_equilibrium(arm):
    """:func:`soro_spt.equilibrium` and the tip pose, one compiled program per arm structure.

    Returns
    -------
    tuple
        ``(q, info, g)``: the strains (6N,), the solver's diagnostics, the tip pose (4, 4).

    Raises
    ------
    RuntimeError
        When it did not converge (the message gives the load fraction reached and the residual).
    """
    q, info, g = jax.block_until_ready(_equilibrium_and_tip(arm))
    if not bool(info.converged):
        raise RuntimeError(f"equilibrium of the {arm.num_pieces}-piece arm did not converge: load "
                           f"fraction {float(info.load_fraction):.3g}, residual {float(info.residual):.2e}")
    return q, info, g


def paper_equilibrium(num_pieces=6):
    """Static equilibrium of the ``paper`` arm (gravity + buoyancy + 10 N tip load).

    Returns
    -------
    tuple
        ``(q, info, g)`` as :func:`solve_equilibrium`.
    """
    return solve_equilibrium(paper_arm(num_pieces))


def cantilever_table(pieces=(1, 2, 4, 8, 16), length=2.0, force=1e-3):
    """Static tip deflection of the small-load cantilever against Timoshenko.

    ``dcm`` material, gravity off, ``length`` in N equal pieces, tip load ``force`` along
    base +y (:func:`soro_spt.oracles.cases.cantilever_arm`).

    Returns
    -------
    dict
        ``length``, ``force`` and ``rows``, one per N: ``N``, ``deflection`` (PCS tip y, m),
        ``timoshenko`` (m), ``rel_error`` (to it), ``pcs_linear`` (the linear PCS prediction,
        m), ``residual`` (force), and from the second row on ``order``, ``log|e_prev / e| /
        log(N / N_prev)``.
    """
    rows = []
    for N in pieces:
        arm = cantilever_arm(N, length, force)
        q, info, g = solve_equilibrium(arm)
        y = float(g[1, 3])
        ref = timoshenko(arm)
        rows.append({"N": N, "deflection": y, "timoshenko": ref, "rel_error": (y - ref) / ref,
                     "pcs_linear": pcs_prediction(arm), "residual": float(info.force_residual)})
    for prev, row in zip(rows, rows[1:]):
        row["order"] = math.log(abs(prev["rel_error"] / row["rel_error"])) / math.log(
            row["N"] / prev["N"])
    return {"length": length, "force": force, "rows": rows}


def large_deflection_table(pieces=(1, 2, 4, 8, 16), length=2.0, force=10.0):
    """PCS static tip under a large dead tip load against the Reissner elastica.

    ``dcm`` material, gravity off, ``length`` in N equal pieces, tip load ``force`` along
    base +y (perpendicular to the undeformed axis). PCS: :func:`soro_spt.equilibrium`;
    reference: :func:`soro_spt.oracles.elastica.for_arm` (shooting on the continuum
    rod, same stiffnesses).

    Returns
    -------
    dict
        ``length``, ``force``, ``load_parameter`` ``F L^2 / (E J)``, ``elastica`` (tip,
        rotation, base moment, error estimate, RK4 steps) and ``rows``, one per N: the PCS
        tip ``tip_x``, ``tip_y`` (m), ``rotation`` (rad), ``position_error``
        ``|p_PCS(L) - p(L)|`` (m), ``relative_error`` (over L), ``rotation_error``
        ``theta_PCS(L) - theta(L)`` (rad), the solver's residual and counts, and from the
        second row on the observed orders ``log|e_prev / e| / log(N / N_prev)`` of both
        errors (``order``, ``rotation_order``).
    """
    probe = cantilever_arm(1, length, force)
    ref = elastica.for_arm(probe)
    EJ = float(probe.young) * math.pi * float(probe.radius) ** 4 / 4
    rows = []
    for N in pieces:
        arm = cantilever_arm(N, length, force)
        q, info, g = solve_equilibrium(arm)
        g = np.asarray(g)
        x, y, rot = float(g[0, 3]), float(g[1, 3]), math.atan2(g[1, 0], g[0, 0])
        err = math.hypot(x - ref.tip[0], y - ref.tip[1])
        rows.append({"N": N, "tip_x": x, "tip_y": y, "rotation": rot, "position_error": err,
                     "relative_error": err / length, "rotation_error": rot - ref.rotation,
                     "residual": float(info.residual), "newton_solves": int(info.attempts),
                     "load_steps": int(info.load_steps), "newton_steps": int(info.newton_steps)})
    for prev, row in zip(rows, rows[1:]):
        r = math.log(row["N"] / prev["N"])
        row["order"] = math.log(prev["position_error"] / row["position_error"]) / r
        row["rotation_order"] = math.log(abs(prev["rotation_error"] / row["rotation_error"])) / r
    return {"length": length, "force": force, "load_parameter": force * length**2 / EJ,
            "elastica": {"tip_x": ref.tip[0], "tip_y": ref.tip[1], "rotation": ref.rotation,
                         "rotation_deg": math.degrees(ref.rotation), "base_moment": ref.base_moment,
                         "error_estimate": ref.error, "rk4_steps": ref.steps},
            "rows": rows}


def energy_drift(tolerances=(1e-7, 1e-8, 1e-10), t1=2.0, num_pieces=2, seed=1):
    """Max energy drift ``|E(t) - E(0)|`` over ``[0, t1]`` relative to ``max_t T(t)``.

    The conservative ``paper`` arm (no viscosity, no drag; gravity, buoyancy, tip load) from
    :func:`soro_spt.oracles.cases.bent_state` (0.5 rad), Dopri5 at ``rtol = atol = tol``.
    ``T`` is the scale because the total has an arbitrary gravity zero.

    Returns
    -------
    dict
        ``num_pieces``, ``t1`` and ``rows``, one per tolerance: ``tol``, ``drift``,
        ``steps`` (accepted), ``E0`` and ``T_max`` (J).
    """
    arm = _energy_arm(num_pieces)
    q0, qd0 = bent_state(arm, 0.5, seed)
    rows = []
    for tol in tolerances:
        E, T, steps = _energy_run(arm, q0, qd0, jnp.asarray(tol), t1)
        rows.append({"tol": tol, "drift": float(jnp.max(jnp.abs(E - E[0])) / jnp.max(T)),
                     "steps": int(steps), "E0": float(E[0]), "T_max": float(jnp.max(T))})
    return {"num_pieces": num_pieces, "t1": t1, "rows": rows}


def _energy_arm(num_pieces):
    return paper_arm(num_pieces, viscosity=0.0, drag_normal=0.0, drag_tangent=0.0)


@eqx.filter_jit
def _energy_run(arm, q0, qd0, tol, t1):
    """Dopri5 over ``[0, t1]`` (``t1`` static); energy and kinetic energy at 81 samples."""
    rhs = lambda t, y, arm: (y[1], forward_dynamics(arm, y[0], y[1]))  # noqa: E731
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Dopri5(), 0.0, t1, 1e-3, (q0, qd0), args=arm,
        stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, t1, 81)), max_steps=200_000)
    q, qd = sol.ys
    T = jax.vmap(kinetic_energy, (None, 0, 0))(arm, q, qd)
    V = jax.vmap(potential_energy, (None, 0))(arm, q)
    return T + V, T, sol.stats["num_accepted_steps"]


def programs(config):
    """The compiled programs of a run of the studies, to compile them first.

    Parameters
    ----------
    config : mapping
        ``cantilever``, ``large_deflection`` (the N of those tables), ``equilibrium_case``
        (:func:`quadrature_study`'s ``equilibrium``), ``paper_claim`` (whether it runs),
        ``points`` (:func:`quadrature_study`'s ``K``); other keys are ignored.

    Returns
    -------
    list of (str, callable)
        ``(label, thunk)`` per program; each thunk compiles it and runs it once, so that the
        studies find it compiled. They may run on several threads (XLA compiles outside the GIL).
    """
    out = []
    for N in sorted(set(config["cantilever"]) | set(config["large_deflection"])):  # longest first
        out.append((f"equilibrium N={N}", lambda N=N: solve_equilibrium(cantilever_arm(N))))
    if config["equilibrium_case"]:
        out.append(("equilibrium paper N=6", lambda: solve_equilibrium(paper_arm(6))))
    arm = _energy_arm(2)
    q0, qd0 = bent_state(arm, 0.5, 1)
    out.append(("energy", lambda: _energy_run(arm, q0, qd0, jnp.asarray(1e-7), 2.0)))
    if config["paper_claim"]:
        q, qd = bent_state(paper_arm(3), 1.0)
        for rule in (f"gauss_{REFERENCE_POINTS}", "trapezoid_13", "trapezoid_41"):
            out.append((f"oracle {rule}", lambda rule=rule, q=q, qd=qd: _oracle(3, rule)(q, qd)))
    for N in (3, 6) if config["equilibrium_case"] else (3,):
        q, qd = bent_state(paper_arm(N), 1.0)
        for K in sorted(set(config["points"]) | {REFERENCE_POINTS}):
            a = paper_arm(N, quadrature_points=K)
            out.append((f"M, qdd N={N} K={K}", lambda a=a, q=q, qd=qd: _mass_and_accel(a, q, qd)))
    return [(label, lambda f=f: jax.block_until_ready(f())) for label, f in out]
