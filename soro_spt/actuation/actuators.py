r"""Actuators a real arm has: tendons (cables that only pull) and pneumatic chambers.

Both are routed paths (:mod:`soro_spt.actuation.routing`): a tendon of tension
``T >= 0`` whose path has length ``l(q)`` does the virtual work ``-T dl``, so its
generalised force is ``u = -T (dl/dq)^T``; a chamber of effective area ``A`` at
pressure ``p`` does ``+p A dl`` (it lengthens the side it lies on, bending the arm
away from it and stretching it): ``u = +p A (dl/dq)^T``. On a straight rod a tendon
at ``d = (0, y, z)`` gives the moment ``T L (0, -z, y)`` and the compression
``-T L e_x`` on each piece of length ``L`` it runs through, so a tendon at ``+y``
bends the arm toward ``+y``; a chamber at ``+y`` bends it toward ``-y``.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..arm import as_float_array, concrete

__all__ = ["Tendon", "Chamber", "RoutedPath"]


def _as_pieces(pieces):
    """A hashable spelling of ``pieces`` (lists become tuples); checked in ``__check_init__``."""
    if isinstance(pieces, (list, tuple)):
        return tuple(int(p) if isinstance(p, np.integer) else p for p in pieces)
    return pieces


def _check_pieces(owner, pieces):
    if pieces is None:
        return None
    ok = (isinstance(pieces, (tuple, list)) and len(pieces) == 2
          and all(isinstance(p, (int, np.integer)) and not isinstance(p, bool) for p in pieces))
    if not ok:
        raise ValueError(f"{owner}.pieces must be None or (first, last), two integers, "
                         f"got {pieces!r}")
    first, last = int(pieces[0]), int(pieces[1])
    if first < 0:
        raise ValueError(f"{owner}.pieces must have first >= 0, got {pieces!r}")
    if first > last:
        raise ValueError(f"{owner}.pieces must have first <= last, got first={first} > last={last}")
    return (first, last)


def _check_finite(owner, name, value):
    v = concrete(value)
    if v is not None and v.size and not np.all(np.isfinite(v)):
        raise ValueError(f"{owner}.{name} must be finite, got {v.tolist()}")


class RoutedPath(eqx.Module):
    """A path at ``offset`` through ``pieces`` (see :class:`Tendon`)."""

    offset: jax.Array = eqx.field(converter=as_float_array)
    pieces: tuple[int, int] | None = eqx.field(static=True, default=None, kw_only=True,
                                               converter=_as_pieces)

    #: How an effort of this actuator scales ``(dl/dq)^T`` into a generalised force.
    effort_name: ClassVar[str] = "effort"
    effort_unit: ClassVar[str] = ""

    def __check_init__(self):
        owner = type(self).__name__
        _check_pieces(owner, self.pieces)
        shape = self.offset.shape
        if shape not in ((2,),) and not (len(shape) == 2 and shape[1] == 2 and shape[0] >= 1) \
                and not (len(shape) == 3 and shape[1:] == (2, 2) and shape[0] >= 1):
            raise ValueError(
                f"{owner}.offset must have shape (2,) (one (y, z) for every piece it runs "
                f"through), (n_span, 2) (one per piece) or (n_span, 2, 2) (per piece, (y, z) "
                f"at its start and at its end), got shape {shape}")
        _check_finite(owner, "offset", self.offset)
        if self.pieces is not None and len(shape) > 1:
            n_span = self.pieces[1] - self.pieces[0] + 1
            if shape[0] != n_span:
                raise ValueError(
                    f"{owner}.offset has one row per piece of its span pieces={self.pieces} "
                    f"({n_span} pieces), got {shape[0]} rows")

    def span(self, num_pieces: int) -> tuple[int, int]:
        """``(first, last)`` on an arm of ``num_pieces`` pieces; ``ValueError`` if it does not fit."""
        owner = type(self).__name__
        first, last = (0, num_pieces - 1) if self.pieces is None else self.pieces
        if last >= num_pieces:
            raise ValueError(f"{owner}.pieces={self.pieces} runs outside the arm: its pieces are "
                             f"0..{num_pieces - 1}")
        n_span = last - first + 1
        if self.offset.ndim > 1 and self.offset.shape[0] != n_span:
            raise ValueError(f"{owner}.offset has {self.offset.shape[0]} rows, expected one per "
                             f"piece of the {num_pieces}-piece arm ({n_span})")
        return first, last

    def piece_offsets(self, num_pieces: int) -> jax.Array:
        """``(N, 2, 2)``: per piece, ``(y, z)`` at its start and end (zero outside the span)."""
        first, last = self.span(num_pieces)
        n_span = last - first + 1
        d = self.offset
        if d.ndim == 1:
            d = jnp.broadcast_to(d, (n_span, 2, 2))
        elif d.ndim == 2:
            d = jnp.broadcast_to(d[:, None, :], (n_span, 2, 2))
        out = jnp.zeros((num_pieces, 2, 2), d.dtype)
        return out.at[first:last + 1].set(d)

    def scale(self) -> jax.Array:
        """The factor of ``(dl/dq)^T`` in the generalised force of a unit effort."""
        raise NotImplementedError


class Tendon(RoutedPath):
    r"""A tendon (cable) routed at a body-frame ``offset`` (m) through ``pieces``.

    - ``offset``: ``(2,)``, the ``(y, z)`` offset from the centreline on every piece it
      runs through; ``(n_span, 2)``, one per piece (the tendon passes a guide at each piece
      boundary); or ``(n_span, 2, 2)``, per piece the offset at its start and at its end,
      varying linearly in between (converging routing).
    - ``pieces``: ``(first, last)``, inclusive; ``None`` (default): every piece. It ends
      (is anchored) at the end of piece ``last``.

    Its effort is the tension ``T`` (N), ``>= 0`` by default in an
    :class:`~soro_spt.actuation.Actuation`; ``u = -T (dl/dq)^T``.
    """

    effort_name: ClassVar[str] = "tension"
    effort_unit: ClassVar[str] = "N"

    def scale(self):
        return -jnp.ones((), self.offset.dtype)


class Chamber(RoutedPath):
    r"""A pneumatic chamber of effective ``area`` (m^2) at a body-frame ``offset`` (m).

    ``offset`` and ``pieces`` as for :class:`Tendon`. Its effort is the pressure ``p``
    (Pa, above ambient), ``>= 0`` by default; ``u = +p area (dl/dq)^T``: it bends the arm
    away from the chamber (moment ``p area |d|`` on a straight rod) and stretches it
    (force ``p area``).
    """

    area: jax.Array = eqx.field(converter=as_float_array)

    effort_name: ClassVar[str] = "pressure"
    effort_unit: ClassVar[str] = "Pa"

    def __check_init__(self):
        if self.area.shape != ():
            raise ValueError(f"Chamber.area must be a scalar, got shape {self.area.shape}")
        _check_finite("Chamber", "area", self.area)
        a = concrete(self.area)
        if a is not None and not a > 0:
            raise ValueError(f"Chamber.area must be > 0 (m^2), got {float(a)!r}")

    def scale(self):
        return self.area
