r"""The stiff solver: the plant's own viscoelastic forces implicit, everything else explicit.

The closed loops that keep the arm's Kelvin-Voigt forces (PD, the robust regulator, the
open-loop arm, torques held between samples) are stiff: the light modes relax viscously
at rates of 1e3-1e4 s^-1, and an explicit solver's steps are bounded by stability, not
accuracy. The stiffness sits in one known, linear term of the plant,

    qdd = M(q)^{-1} (s(q, qd) + u),   s = - K (q - q*) - Y qd + (the rest),

so :class:`ViscoelasticSplit` integrates each period as an IMEX problem
``y' = f_E(y) + f_I(y)`` with

    f_I(q, qd) = (0, - M_k^{-1} ((K + Kq) q + (Y + Kqd) qd)),     f_E = f - f_I,

``M_k = M(q_k)`` at the start of the period (one mass matrix and one Cholesky
factorisation per period) and ``Kq``, ``Kqd`` the controller's own linear feedback
when its law acts between samples (:meth:`LinearFeedback.feedback_gains`: PD's ``Kp``,
``Kd``; zero for a torque held over the period). Constant terms do not matter: the
split only moves the stiff linear part from the explicit to the implicit side.
``f_I`` is linear with a constant Jacobian, so the Newton iterations of the implicit
stages are cheap (no Jacobian of the arm's dynamics by automatic differentiation, which is what makes a fully implicit solver such as
``diffrax.Kvaerno5`` slow here: ~20 ms per step at 6 pieces), and ``f_E`` keeps only a
residual stiffness ``(M(q)^{-1} - M_k^{-1})(K, Y)``, small while ``q`` stays near
``q_k`` over a period. The IMEX method is a diffrax additive Runge--Kutta solver
(``KenCarp4`` by default). It pays where a period is long (the continuous PD law with
samples 0.05-0.25 s apart: 3.9-5.1x faster than Dopri5) or a high-gain law acts
between samples; at the paper's gains and 10 ms periods Dopri5 is faster.
Measurements: docs/performance.md, "Stiff solver".

Only the full plant is split (``plant="full"``).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
import optimistix as optx

from ..control.protocol import LinearFeedback
from ..dynamics import solve_mass
from ..terms import ModelTerms
from ._stability import StabilityCap, real_stability_limit

__all__ = ["ViscoelasticSplit", "Unsplit", "as_integrator", "imex_solver", "IMEX_SOLVERS"]

#: diffrax's additive Runge--Kutta (IMEX) solvers, by order.
IMEX_SOLVERS = {3: diffrax.KenCarp3, 4: diffrax.KenCarp4, 5: diffrax.KenCarp5}


class Unsplit(eqx.Module):
    """A plain diffrax solver on the whole field (what every solver instance becomes)."""

    solver: diffrax.AbstractSolver

    def ode_terms(self, field, y, args):
        return diffrax.ODETerm(field), args

    def takes_first_stage(self) -> bool:
        """Whether a period's first field evaluation, already made by the caller, can be
        handed to the solver: an explicit Runge-Kutta method whose last stage is the next
        step's first (FSAL: Dopri5, Tsit5, Bosh3), whose state is that evaluation."""
        return isinstance(self.solver, diffrax.AbstractERK) and bool(self.solver.tableau.fsal)

    def first_stage_state(self, f0):
        """The FSAL solver's state holding ``f0`` as its first stage (diffrax's
        ``(first_step, f0)``: ``first_step`` false, so the stage is not re-evaluated)."""
        return jnp.asarray(False), f0

    def stability_cap(self) -> StabilityCap | None:
        """The step cap of a differentiated run: for an explicit Runge-Kutta method, from
        its tableau's stability limit; ``None`` for any other solver."""
        if not isinstance(self.solver, diffrax.AbstractERK):
            return None
        return StabilityCap(real_stability_limit(self.solver.tableau))

    def explicit_field(self, field):
        """The part of the field the method treats explicitly: all of it."""
        return field


class ViscoelasticSplit(eqx.Module):
    """IMEX integration of the full plant: its Kelvin-Voigt forces through the mass matrix
    of the period's first state implicit, the rest explicit (module docstring).

    **Arguments:** ``solver``: a diffrax IMEX solver (``KenCarp3/4/5``), which takes
    ``MultiTerm(explicit, implicit)``; default :func:`imex_solver` (``KenCarp4`` with a
    Newton root finder).
    """

    solver: diffrax.AbstractSolver = eqx.field(default_factory=lambda: imex_solver())

    def __check_init__(self):
        if not isinstance(self.solver, tuple(IMEX_SOLVERS.values())):
            raise TypeError(f"ViscoelasticSplit.solver must be a diffrax IMEX solver "
                            f"(KenCarp3, KenCarp4 or KenCarp5), got {self.solver!r}")

    def takes_first_stage(self) -> bool:
        """False: the split's terms are not the plain field (:meth:`Unsplit.takes_first_stage`)."""
        return False

    def stability_cap(self) -> StabilityCap:
        """The step cap of a differentiated run, from the explicit tableau of the IMEX
        pair and the spectral radius of ``f_E`` (:meth:`explicit_field`)."""
        return StabilityCap(real_stability_limit(self.solver.tableau.tableaus[0]))

    def explicit_field(self, field):
        """``f_E``, the part integrated explicitly (reads ``args`` as :meth:`ode_terms`
        returns them)."""
        return _explicit(field)

    def ode_terms(self, field, y, args):
        """``(MultiTerm(f_E, f_I), args with the frozen linear part)`` for one period of
        the full plant from ``y = (q, qd)``; ``args["arm"]`` is the plant."""
        arm = args["arm"]
        plant = ModelTerms(arm, *y)
        Kq, Kqd = jnp.diag(arm.stiffness), jnp.diag(arm.damping)
        gains = None
        if "controller" in args:  # the law is re-formed at the state: its feedback acts
            model = args["model"]
            seen = plant if model is None else ModelTerms(model, *y)
            ctrl = args["controller"]
            gains = ctrl.feedback_gains(seen) if isinstance(ctrl, LinearFeedback) else None
        if gains is not None:
            Kq, Kqd = Kq + gains[0], Kqd + gains[1]
        M = plant.mass_matrix()
        stiff = (solve_mass(M, Kq), solve_mass(M, Kqd))
        return (diffrax.MultiTerm(diffrax.ODETerm(_explicit(field)), diffrax.ODETerm(_implicit)),
                dict(args, viscoelastic=stiff))


def imex_solver(order: int = 4) -> diffrax.AbstractSolver:
    """diffrax's ``KenCarp{order}`` with Newton's method on the implicit stages (tolerances
    from the step-size controller). Newton, not diffrax's default ``VeryChord``: with
    ``VeryChord`` the KenCarp stages of this split were rejected until the step hit
    ~1e-6 s (diffrax 0.7.2; docs/performance.md); ``f_I`` is linear, so Newton converges
    in one iteration and its Jacobian is a constant matrix."""
    return IMEX_SOLVERS[order](root_finder=diffrax.with_stepsize_controller_tols(optx.Newton)())


def _implicit(t, y, args):
    """``f_I = (0, -M_k^{-1} (Kq q + Kqd qd))``, linear in ``y``."""
    A_q, A_qd = args["viscoelastic"]
    q, qd = y
    return jnp.zeros_like(qd), -(A_q @ q + A_qd @ qd)


def _explicit(field):
    def f(t, y, args):
        dq, dqd = field(t, y, args)
        return dq, dqd - _implicit(t, y, args)[1]

    return f


def as_integrator(solver, plant: str):
    """``solver`` (``None``: ``diffrax.Dopri5()``, a diffrax solver, or a
    :class:`ViscoelasticSplit`) as an object with ``.solver`` and ``.ode_terms``; clear errors."""
    solver = diffrax.Dopri5() if solver is None else solver
    if isinstance(solver, ViscoelasticSplit):
        if plant != "full":
            raise ValueError(f"solver=ViscoelasticSplit(...) splits the full plant's field; "
                             f"plant must be 'full', got {plant!r} (use a diffrax solver)")
        return solver
    if not isinstance(solver, diffrax.AbstractSolver):
        raise TypeError(f"solver must be a diffrax solver instance (e.g. diffrax.Dopri5()) or "
                        f"soro_spt.stiff_solver(), got {solver!r}")
    if isinstance(solver, tuple(IMEX_SOLVERS.values())):
        raise TypeError(f"solver {type(solver).__name__} is an IMEX solver: it needs a split "
                        f"field; pass ViscoelasticSplit({type(solver).__name__}()) "
                        f"(soro_spt.stiff_solver())")
    return Unsplit(solver)
