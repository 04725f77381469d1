r"""Static equilibrium of a PCS arm: ``s(q, 0) + u = 0``.

``s(q, 0)`` (:func:`soro_spt.noncontrol_forces` at rest): elastic, gravity/buoyancy and
dead tip load; ``u``: a constant generalised force, plus ``B(q) a`` of constant efforts
of an :class:`~soro_spt.actuation.Actuation` (still the gradient of a potential,
:mod:`soro_spt.loads`). With ``lambda`` in ``(0, 1]`` scaling every load, the loaded
problem is

    r(q; lambda) = K^{-1} (s_lambda(q, 0) + lambda u) = 0,

solved for ``q`` (6N,) by Newton's method (:class:`optimistix.Newton`). Since
``s(q, 0) + u`` is minus the gradient of the potential energy
``V(q) - u . q``, the Jacobian ``-H = ds/dq`` is symmetric; Newton runs in the
scaled variables ``y = D q`` on

    rho(y) = -D^{-1} (s_lambda(q, 0) + lambda u) / k,   D = sqrt(K / k),

(``k`` the geometric mean of the diagonal ``K``), whose Jacobian
``D^{-1} H D^{-1} / k`` is symmetric, dimensionless and, at a stable
equilibrium, positive definite. Newton's iterates are those of plain Newton on
``s + u = 0`` (it is affine invariant); the scaling only sets what the
tolerances measure (strain-like units). With ``stable=True`` (default) each
Newton step is a Cholesky solve, which fails wherever ``H`` is not positive
definite, so a converged solve is a stable equilibrium (a local minimum of the
potential energy); ``stable=False`` uses LU and accepts any root.

**Load continuation.** Newton is first tried at the full load from ``q0``. If
it does not converge (with ``stable=True`` this includes an iterate where ``H``
is not positive definite: at the straight rod a large transverse tip load
couples twist and out-of-plane bending into an indefinite ``H``), ``lambda`` is
advanced from 0 to 1 in adaptive steps, each solve starting from the last
converged ``q``: a failed step is retried with a quarter of the increment, a
converged one doubles the next increment. The search is one ``lax.while_loop``
(``jit`` and ``vmap`` work; one Newton solver is compiled).

**Derivatives** (forward and reverse mode, with respect to every array leaf of the
:class:`~soro_spt.Arm`, ``u``, the efforts and the actuation) come from the implicit function theorem at the
returned root, ``dq/dp = -(dr/dq)^{-1} dr/dp`` (a custom JVP; one LU solve of the
assembled ``dr/dq``, no run-time check, so no host callback), not from the iterations.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .arm import Arm, concrete, rest_strain
from .loads import StaticLoad, checked_load, static_force
from .kinematics import check_strain

__all__ = ["equilibrium", "EquilibriumError", "EquilibriumInfo"]


class EquilibriumError(ValueError):
    """:func:`equilibrium` did not converge (the message says how far it got and what it tried)."""


class EquilibriumInfo(eqx.Module):
    """Diagnostics of :func:`equilibrium` (scalars; batched under ``vmap``).

    - ``converged``: the full-load Newton solve succeeded.
    - ``residual``: ``max |K^{-1} (s(q, 0) + u)|`` at the returned ``q`` (strain units).
    - ``force_residual``: ``max |s(q, 0) + u|`` (N and N m mixed).
    - ``load_fraction``: the largest ``lambda`` at which Newton converged (1 on success).
    - ``attempts``: Newton solves of the search (1 when the full load converged from ``q0``).
    - ``load_steps``: of them, the converged ones; 1 without continuation.
    - ``smallest_step``: the smallest load increment tried.
    - ``newton_steps``: Newton iterations over all solves, the final one included.
    """

    converged: jax.Array
    residual: jax.Array
    force_residual: jax.Array
    load_fraction: jax.Array
    attempts: jax.Array
    load_steps: jax.Array
    smallest_step: jax.Array
    newton_steps: jax.Array


def _residual(q, args):
    """``r(q; lambda) = K^{-1} (s_lambda(q, 0) + lambda u(q))``, (6N,)."""
    arm, load, lam = args
    return static_force(arm, load, lam, q) / arm.stiffness


def _scales(arm: Arm):
    """``D = sqrt(K / k)`` (6N,) and ``k``, the geometric mean of the diagonal ``K``."""
    K = arm.stiffness
    k = jnp.exp(jnp.mean(jnp.log(K)))
    return jnp.sqrt(K / k), k


def _newton_residual(y, args):
    """``rho(y) = -D^{-1} (s_lambda(q, 0) + lambda u) / k`` at ``q = D^{-1} y`` (module docstring).

    Its Jacobian ``D^{-1} H D^{-1} / k``, ``H = -ds/dq``, is symmetric.
    """
    arm, load, lam = args
    D, k = _scales(arm)
    return -static_force(arm, load, lam, y / D) / (D * k)


class _Options(eqx.Module):
    """Solver settings: the static ones select a compilation, the arrays do not."""

    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    stable: bool = eqx.field(static=True)
    max_attempts: jax.Array  # traced: changing it does not recompile
    min_step: jax.Array


class _Search(eqx.Module):
    """Outcome of the continuation search (no residual: that costs another trace)."""

    converged: jax.Array
    load_fraction: jax.Array
    attempts: jax.Array
    load_steps: jax.Array
    smallest_step: jax.Array
    newton_steps: jax.Array


def _search(inputs):
    """Newton at the full load from ``q0``, then adaptive load continuation (module docstring).

    Returns ``(q, _Search)``; ``q`` is the last converged iterate (at ``lambda = 1`` on success).
    """
    arm, load, q0, opt = inputs
    one = jnp.ones((), q0.dtype)
    D, _ = _scales(arm)
    if opt.stable:  # Cholesky: NaN (a failed solve) wherever H is not positive definite
        solver, tags = lx.Cholesky(), frozenset({lx.symmetric_tag, lx.positive_semidefinite_tag})
    else:
        solver, tags = lx.LU(), frozenset()
    newton = optx.Newton(rtol=opt.rtol, atol=opt.atol, linear_solver=solver)

    def cond(c):
        lam, _, step, attempts, _, _, _ = c
        return (lam < 1) & (attempts < opt.max_attempts) & (step >= opt.min_step)

    def body(c):
        lam, y, step, attempts, accepted, smallest, iters = c
        target = jnp.minimum(lam + step, 1.0)
        sol = optx.root_find(_newton_residual, newton, y, (arm, load, target), max_steps=opt.max_steps,
                             adjoint=optx.RecursiveCheckpointAdjoint(), throw=False, tags=tags)
        ok = (sol.result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(sol.value))
        return (jnp.where(ok, target, lam), jnp.where(ok, sol.value, y),
                jnp.where(ok, 2 * step, step / 4), attempts + 1, accepted + ok,
                jnp.minimum(smallest, target - lam), iters + sol.stats["num_steps"])

    zero = jnp.zeros((), jnp.int32)
    lam, y, _, attempts, accepted, smallest, iters = jax.lax.while_loop(
        cond, body, (0 * one, D * q0, one, zero, zero, one, zero))
    return y / D, _Search(converged=lam >= 1, load_fraction=lam, attempts=attempts,
                          load_steps=accepted, smallest_step=smallest, newton_steps=iters)


@eqx.filter_custom_jvp
def _root(arm, load, q0, opt):
    """:func:`_search`'s ``(q, record)``; derivatives by the implicit function theorem."""
    return _search((arm, load, q0, opt))


@_root.def_jvp
def _root_jvp(primals, tangents):
    """``q' = -(dr/dq)^{-1} (dr/d(arm, load) . (arm', load'))`` at the root (none from ``q0``)."""
    arm, load, q0, opt = primals
    t_arm, t_u = tangents[:2]
    q, search = _root(arm, load, q0, opt)
    none = jax.tree.map(lambda _: None, search)
    one = jnp.ones((), q.dtype)
    if not jax.tree.leaves((t_arm, t_u)):  # only q0 has a tangent: the root does not move
        return (q, search), (None, none)
    _, t_r = eqx.filter_jvp(lambda arm, load: _residual(q, (arm, load, one)), (arm, load), (t_arm, t_u))
    dr_dq = jax.jacfwd(lambda y: _residual(y, (arm, load, one)))(q)
    t_q = -jnp.linalg.solve(dr_dq, t_r)  # an LU solve JAX transposes (no lineax check)
    return (q, search), (t_q, none)


_equilibrium = eqx.filter_jit(_root)


def _info(arm, load, q, search: _Search) -> EquilibriumInfo:
    r = _residual(q, (arm, load, jnp.ones((), q.dtype)))
    return EquilibriumInfo(residual=jnp.max(jnp.abs(r)), force_residual=jnp.max(jnp.abs(r * arm.stiffness)),
                           **vars(search))


_info_jit = eqx.filter_jit(_info)


def _positive(name, value, integer=False, upper=None):
    kind = "an integer" if integer else "a number"
    ok = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.floating, np.integer))
    if isinstance(value, bool) or not ok or not math.isfinite(value) or value <= 0 \
            or (upper is not None and value > upper):
        bound = f"in (0, {upper}]" if upper is not None else "> 0"
        raise ValueError(f"{name} must be {kind} {bound}, got {value!r}")


def _failure_message(info: EquilibriumInfo, opt: _Options) -> str:
    lam = float(info.load_fraction)
    kind = "stable-equilibrium Newton (Cholesky)" if opt.stable else "Newton (LU)"
    tried = (f"{kind} with max_steps={opt.max_steps} per solve at the full load from q0, then load "
             f"continuation: {int(info.attempts)} solves in all (max_load_steps={int(opt.max_attempts)}), "
             f"{int(info.load_steps)} converged, smallest load increment {float(info.smallest_step):.3g} "
             f"(min_load_step={float(opt.min_step):g})")
    return (f"equilibrium did not converge: reached load fraction {lam:.6g} of 1; at its last "
            f"converged q the full-load residual is max|K^-1 (s(q, 0) + u)| = {float(info.residual):.3e} "
            f"(max|s(q, 0) + u| = {float(info.force_residual):.3e} N or N m). Tried: {tried}. "
            f"Raise max_load_steps or max_steps, lower min_load_step, or give a closer q0.")


def equilibrium(arm: Arm, u=None, *, actuation=None, efforts=None, q0=None, rtol: float = 1e-10, atol: float = 1e-10,
                max_steps: int = 40, max_load_steps: int = 64, min_load_step: float = 1e-4,
                stable: bool = True, throw: bool = True, return_info: bool = False):
    r"""Static equilibrium ``q`` (6N,) of ``s(q, 0) + u + B(q) a = 0`` (module docstring).

    **Arguments:**

    - ``arm``: the :class:`~soro_spt.Arm`; gravity/buoyancy and ``arm.tip_force`` are the loads.
    - ``u``: constant generalised force (6N,), default 0 (units of ``s``: N m and N).
    - ``actuation``, ``efforts``: an :class:`~soro_spt.actuation.Actuation` and constant
      efforts ``a`` (m,), not clipped to its bounds; both or neither (derivatives reach
      the efforts and the actuation's offsets and areas).
    - ``q0``: initial guess (6N,), default ``rest_strain(arm)``.
    - ``rtol``, ``atol``: a Newton solve stops when, in the scaled variables of the module
      docstring, the step ``|dy_i| < atol + rtol |y_i|`` and the residual ``|rho_i| < atol``
      for every ``i`` (``rho_i = -sqrt(K_i / k) r_i``, ``r = K^{-1}(s + u)`` the strain
      residual); the returned ``q`` is one step further, so its residual is near round-off.
    - ``max_steps``: Newton iterations per solve.
    - ``max_load_steps``: Newton solves in the continuation search (the full-load try included).
    - ``min_load_step``: the search gives up when the load increment falls below this.
    - ``stable``: Newton steps by Cholesky, which fail where the Hessian of the potential
      energy ``H = -ds/dq`` is not positive definite, so the result is a stable equilibrium;
      this keeps a full-load solve from landing on another branch (e.g. a looped rod, found
      by plain Newton from the rest strain under a 60 N tip load). ``stable=False``: LU,
      any root is accepted.
    - ``throw``: on failure, raise (see below); with ``throw=False`` the returned ``q`` is NaN
      instead (also under ``jit``/``vmap``: only the failed members are NaN).
    - ``return_info``: also return an :class:`EquilibriumInfo`.

    **Returns:** ``q``, or ``(q, info)`` with ``return_info=True``.

    **Failure.** Called eagerly, a non-converged solve raises :class:`EquilibriumError` (a
    ``ValueError``) giving the residual reached, the load fraction reached and the solves
    tried. Under ``jax.jit`` (or ``vmap``/``grad`` of a jitted caller), where the outcome is
    not known at trace time, ``throw=True`` attaches an ``equinox.error_if`` check: running
    the compiled function raises a runtime error (``EqxRuntimeError``) naming this function
    (with ``EQX_ON_ERROR=nan``, as the experiments set it, the check returns NaN instead);
    ``throw=False`` returns NaN and leaves checking ``info.converged`` to the caller.

    Invalid arguments raise ``ValueError`` naming the argument (``TypeError`` for a non-Arm).
    """
    if not isinstance(arm, Arm):
        raise TypeError(f"arm must be a soro_spt.Arm, got {type(arm).__name__}")
    u = jnp.zeros(arm.dof) if u is None else check_strain(arm, u, "u")
    load = checked_load(arm, u, actuation, efforts, "equilibrium")
    q0 = rest_strain(arm) if q0 is None else check_strain(arm, q0, "q0")
    for name, value in (("u", u), ("q0", q0)):
        v = concrete(value)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite, got {v.tolist()}")
    _positive("rtol", rtol)
    _positive("atol", atol)
    _positive("max_steps", max_steps, integer=True)
    _positive("max_load_steps", max_load_steps, integer=True)
    _positive("min_load_step", min_load_step, upper=1)
    for name, value in (("stable", stable), ("throw", throw), ("return_info", return_info)):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be True or False, got {value!r}")
    dtype = jnp.result_type(float)
    opt = _Options(float(rtol), float(atol), int(max_steps), stable,
                   jnp.asarray(max_load_steps, jnp.int32), jnp.asarray(min_load_step, dtype))
    load = StaticLoad(u.astype(dtype), load.actuation, load.efforts)
    q, search = _equilibrium(arm, load, q0.astype(dtype), opt)
    converged = concrete(search.converged)
    info = None
    if converged is not None:  # eager: the outcome is known here
        if return_info or (throw and not converged):
            info = _info_jit(arm, load, q, search)
        if throw and not converged:
            raise EquilibriumError(_failure_message(info, opt))
    else:
        if return_info:
            info = _info(arm, load, q, search)
        if throw:
            q = eqx.error_if(q, jnp.logical_not(search.converged),
                             "soro_spt.equilibrium did not converge (Newton with load continuation); "
                             "call it outside jit, or with throw=False and return_info=True, to see "
                             "the residual reached")
    if not throw:
        q = jnp.where(search.converged, q, jnp.nan)
    return (q, info) if return_info else q
