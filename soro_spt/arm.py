r"""Arm parameters (an ``equinox.Module``) and the two presets (docs/model.md, "Parameter presets").

Topology (``num_pieces``, ``quadrature_points``) is static; every physical
quantity is an array leaf, so ``jax.vmap``/``jax.grad`` reach it. Derived
quantities (areas, stiffness, inertia) are properties computed from the leaves,
never cached, so ``eqx.tree_at`` edits propagate.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

# Paper eq. conf_ref: world <- base rotation (base z offset by -90 deg).
PAPER_BASE_ROTATION = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))

#: Default Gauss-Legendre points per piece (docs/model.md, quadrature study).
DEFAULT_QUADRATURE_POINTS = 6


def as_float_array(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def concrete(x):
    """``x`` as a NumPy array, or ``None`` when it is traced (checked later, if at all)."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _require(name, value, ok, expected):
    v = concrete(value)
    if v is None:
        return
    if v.size and not np.all(np.isfinite(v)):
        raise ValueError(f"Arm.{name} must be finite, got {v.tolist()}")
    if not ok(v):
        raise ValueError(f"Arm.{name} must be {expected}, got {v.tolist()}")


class Arm(eqx.Module):
    r"""A multi-piece Cosserat arm under the PCS assumption.

    All lengths in m, moduli in Pa, densities in kg/m^3. ``piece_length`` is a
    scalar (equal pieces) or a ``(num_pieces,)`` array. ``gravity`` is in the
    world frame; ``base_rotation`` maps base to world; ``tip_force`` is a dead
    load in the base frame. ``drag_normal``/``drag_tangent`` are the drag
    coefficients ``Cd``/``Ct`` (docs/model.md); ``added_mass`` is the transverse
    added-mass coefficient ``Ca`` (``rho_f A Ca`` on the two transverse linear
    inertias; 0 by default, as in the paper).
    """

    num_pieces: int = eqx.field(static=True)
    piece_length: jax.Array = eqx.field(converter=as_float_array)
    radius: jax.Array = eqx.field(converter=as_float_array)
    young: jax.Array = eqx.field(converter=as_float_array)
    poisson: jax.Array = eqx.field(converter=as_float_array)
    viscosity: jax.Array = eqx.field(converter=as_float_array)
    density: jax.Array = eqx.field(converter=as_float_array)
    fluid_density: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    drag_normal: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    drag_tangent: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    gravity: jax.Array = eqx.field(converter=as_float_array, default=(0.0, 0.0, 0.0))
    base_rotation: jax.Array = eqx.field(
        converter=as_float_array, default=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    tip_force: jax.Array = eqx.field(converter=as_float_array, default=(0.0, 0.0, 0.0))
    added_mass: jax.Array = eqx.field(converter=as_float_array, default=0.0)
    quadrature_points: int = eqx.field(static=True, default=DEFAULT_QUADRATURE_POINTS)

    def __check_init__(self):
        n = self.num_pieces
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"Arm.num_pieces must be an integer >= 1, got {n!r}")
        k = self.quadrature_points
        if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 1:
            raise ValueError(f"Arm.quadrature_points must be an integer >= 1, got {k!r}")
        if self.piece_length.shape not in ((), (n,)):
            raise ValueError(
                f"Arm.piece_length must be a scalar or have shape ({n},), "
                f"got shape {self.piece_length.shape}")
        for name in ("radius", "young", "poisson", "viscosity", "density", "fluid_density",
                     "drag_normal", "drag_tangent", "added_mass"):
            shape = getattr(self, name).shape
            if shape != ():
                raise ValueError(f"Arm.{name} must be a scalar, got shape {shape}")
        for name in ("gravity", "tip_force"):
            shape = getattr(self, name).shape
            if shape != (3,):
                raise ValueError(f"Arm.{name} must have shape (3,), got shape {shape}")
        if self.base_rotation.shape != (3, 3):
            raise ValueError(
                f"Arm.base_rotation must have shape (3, 3), got shape {self.base_rotation.shape}")
        positive = lambda v: bool(np.all(v > 0))  # noqa: E731
        nonneg = lambda v: bool(np.all(v >= 0))  # noqa: E731
        _require("piece_length", self.piece_length, positive, "> 0")
        for name in ("radius", "young", "density"):
            _require(name, getattr(self, name), positive, "> 0")
        for name in ("viscosity", "fluid_density", "drag_normal", "drag_tangent", "added_mass"):
            _require(name, getattr(self, name), nonneg, ">= 0")
        _require("poisson", self.poisson, lambda v: bool(np.all((v > -1) & (v < 0.5))),
                 "in (-1, 0.5)")
        _require("gravity", self.gravity, lambda v: True, "finite")
        _require("tip_force", self.tip_force, lambda v: True, "finite")

        def orthonormal(R):
            eye = np.eye(3)
            return bool(np.allclose(R.T @ R, eye, atol=1e-9) and np.linalg.det(R) > 0)

        _require("base_rotation", self.base_rotation, orthonormal,
                 "a rotation matrix (R^T R = I, det R = +1)")

    # ---- geometry and material (derived, never stored) ----
    @property
    def lengths(self) -> jax.Array:
        """Per-piece lengths, shape ``(num_pieces,)``."""
        return jnp.broadcast_to(self.piece_length, (self.num_pieces,))

    @property
    def length(self) -> jax.Array:
        return jnp.sum(self.lengths)

    @property
    def area(self):
        return math.pi * self.radius**2

    @property
    def second_moment(self):
        """Bending second moment ``J = pi r^4 / 4``."""
        return math.pi * self.radius**4 / 4

    @property
    def polar_moment(self):
        """Torsion (polar) moment ``I = pi r^4 / 2``."""
        return math.pi * self.radius**4 / 2

    @property
    def shear_modulus(self):
        return self.young / (2 * (1 + self.poisson))

    @property
    def inertia_diag(self) -> jax.Array:
        """Screw inertia per unit length ``Ma = rho diag(I, J, J, A, A, A)`` (+ added mass)."""
        A, J, I = self.area, self.second_moment, self.polar_moment
        added = self.added_mass * self.fluid_density * A
        return jnp.stack([self.density * I, self.density * J, self.density * J,
                          self.density * A, self.density * A + added, self.density * A + added])

    @property
    def stiffness_diag(self) -> jax.Array:
        """``Sigma = diag(G I, E J, E J, E A, G A, G A)`` (per unit length)."""
        A, J, I = self.area, self.second_moment, self.polar_moment
        E, G = self.young, self.shear_modulus
        return jnp.stack([G * I, E * J, E * J, E * A, G * A, G * A])

    @property
    def viscous_diag(self) -> jax.Array:
        """``Y = eta_v diag(I, 3J, 3J, 3A, A, A)`` (per unit length)."""
        A, J, I = self.area, self.second_moment, self.polar_moment
        return self.viscosity * jnp.stack([I, 3 * J, 3 * J, 3 * A, A, A])

    @property
    def stiffness(self) -> jax.Array:
        """Generalised stiffness ``K`` (6N,), diagonal: ``l_n Sigma`` per piece."""
        return (self.lengths[:, None] * self.stiffness_diag[None, :]).reshape(-1)

    @property
    def damping(self) -> jax.Array:
        """Generalised viscous damping ``Y`` (6N,), diagonal: ``l_n Y`` per piece."""
        return (self.lengths[:, None] * self.viscous_diag[None, :]).reshape(-1)

    @property
    def drag_coefficients(self) -> jax.Array:
        """Drag per unit length, body frame: ``f = -|v| c * v``, ``c = rho_f/2 [Ct pi d, Cd d, Cd d]``."""
        d = 2 * self.radius
        return 0.5 * self.fluid_density * jnp.stack(
            [self.drag_tangent * jnp.pi * d, self.drag_normal * d, self.drag_normal * d])

    @property
    def gravity_base(self) -> jax.Array:
        """Gravity in the base frame, ``base_rotation^T g``."""
        return self.base_rotation.T @ self.gravity

    @property
    def net_weight_density(self):
        """``(rho - rho_f) A``: weight minus buoyancy per unit length, over ``|g|``."""
        return (self.density - self.fluid_density) * self.area

    @property
    def dof(self) -> int:
        return 6 * self.num_pieces


def rest_strain(arm: Arm) -> jax.Array:
    """``q* = [0, 0, 0, 1, 0, 0]`` per piece: straight, unstretched. Shape (6N,)."""
    return jnp.tile(jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]), arm.num_pieces)


def paper_arm(num_pieces: int = 6, **overrides) -> Arm:
    """The paper's arm: 2 m total, r = 0.1 m, E = 110 kPa, underwater, 10 N tip load."""
    if not isinstance(num_pieces, (int, np.integer)) or isinstance(num_pieces, bool) \
            or num_pieces < 1:
        raise ValueError(f"num_pieces must be an integer >= 1, got {num_pieces!r}")
    params = dict(
        num_pieces=num_pieces,
        piece_length=2.0 / num_pieces,
        radius=0.1,
        young=110e3,
        poisson=0.45,
        viscosity=3e3,
        density=2000.0,
        fluid_density=997.0,
        drag_normal=0.82,
        drag_tangent=0.0,
        gravity=(-9.81, 0.0, 0.0),
        base_rotation=PAPER_BASE_ROTATION,
        tip_force=(0.0, 10.0, 0.0),
    )
    params.update(overrides)
    return Arm(**params)


def dcm_arm(num_pieces: int = 6, **overrides) -> Arm:
    """The public reference code's arm: 0.2 m pieces, gravity off, otherwise the paper's."""
    params = dict(piece_length=0.2, gravity=(0.0, 0.0, 0.0))
    params.update(overrides)
    return paper_arm(num_pieces, **params)
