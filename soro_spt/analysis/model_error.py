"""Model-error boxes: the controller's model of the arm with relative errors on its
parameters, the box of such errors and its corners."""

from __future__ import annotations

import itertools

import jax.numpy as jnp

from ..arm import paper_arm

__all__ = ["ERROR_PARAMETERS", "model_arm", "box_members", "box_corners"]

#: The parameters a model error acts on: Young's modulus, viscosity, density, tip load.
ERROR_PARAMETERS = ("young", "viscosity", "density", "tip_force")


def _check_errors(errors, who):
    if not hasattr(errors, "keys"):
        raise TypeError(f"{who}: errors must be a mapping of parameter names to relative "
                        f"errors, got {type(errors).__name__}")
    unknown = sorted(set(errors) - set(ERROR_PARAMETERS))
    if unknown:
        raise ValueError(f"{who}: errors names unknown parameters {unknown}; expected some "
                         f"of {list(ERROR_PARAMETERS)}")


def model_arm(pieces: int, errors):
    """The paper arm with relative errors on its parameters (traceable: the errors may
    be traced scalars, e.g. a vmapped batch of members).

    **Arguments:** ``pieces``: the number of pieces (``paper_arm(pieces)``); ``errors``:
    a mapping of some of :data:`ERROR_PARAMETERS` to relative errors ``d`` (a parameter
    ``p`` becomes ``p (1 + d)``; the tip load scales the tip force; missing ones: 0).

    **Returns:** an :class:`~soro_spt.Arm`.
    """
    if not isinstance(pieces, int) or isinstance(pieces, bool) or pieces < 1:
        raise ValueError(f"model_arm: pieces must be a positive integer, got {pieces!r}")
    _check_errors(errors, "model_arm")
    nominal = paper_arm(pieces)
    scale = {p: 1.0 + errors.get(p, 0.0) for p in ERROR_PARAMETERS}
    return paper_arm(pieces, young=nominal.young * scale["young"],
                     viscosity=nominal.viscosity * scale["viscosity"],
                     density=nominal.density * scale["density"],
                     tip_force=nominal.tip_force * jnp.asarray(scale["tip_force"]))


def _check_box(box, who):
    _check_errors(box, who)
    bad = {k: v for k, v in box.items() if not (isinstance(v, (int, float)) and v >= 0)}
    if bad:
        raise ValueError(f"{who}: the box's half-widths must be numbers >= 0, got {bad}")


def box_corners(box) -> list[tuple[str, dict]]:
    """The ``2^k`` corners of a box of relative errors.

    **Arguments:** ``box``: ``{parameter: half-width}`` (``k`` parameters of
    :data:`ERROR_PARAMETERS`).

    **Returns:** ``[(name, {parameter: +-half-width})]``, ``name`` = ``"corner "`` and
    one sign per parameter in the box's order (``"corner +-++"``), all plus first.
    """
    _check_box(box, "box_corners")
    out = []
    for signs in itertools.product((1, -1), repeat=len(box)):
        name = "corner " + "".join("+-"[s < 0] for s in signs)
        out.append((name, {k: s * d for (k, d), s in zip(box.items(), signs)}))
    return out


def box_members(box, groups=("nominal", "singles", "corners")) -> list[tuple[str, dict]]:
    """Members of a box of relative errors, by group.

    **Arguments:** ``box``: ``{parameter: half-width}``; ``groups``: some of
    ``"nominal"`` (the exact model), ``"singles"`` (each parameter at +- its half-width,
    the others exact) and ``"corners"`` (:func:`box_corners`).

    **Returns:** ``[(name, {parameter: relative error})]`` (every parameter of the box
    in each), in the order nominal, singles, corners.
    """
    _check_box(box, "box_members")
    unknown = sorted(set(groups) - {"nominal", "singles", "corners"})
    if unknown or isinstance(groups, str):
        raise ValueError(f"box_members: groups must be some of 'nominal', 'singles', "
                         f"'corners', got {groups!r}")
    zero = dict.fromkeys(box, 0.0)
    out = []
    if "nominal" in groups:
        out.append(("exact", dict(zero)))
    if "singles" in groups:
        for key, d in box.items():
            for sign in (1, -1):
                out.append((f"{key} {'+-'[sign < 0]}{100 * d:g}%", dict(zero, **{key: sign * d})))
    if "corners" in groups:
        out += box_corners(box)
    return out
