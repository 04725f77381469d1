"""Model-error boxes: the controller's model of the arm with relative errors on its
parameters, the box of such errors and its corners, the batches of a robustness map,
one run against a wrong model, the members run one by one, and the summary of such
runs."""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import measures
from ..arm import paper_arm
from ..simulate import simulate
from .metrics import finite_or_none, metrics

__all__ = ["ERROR_PARAMETERS", "EXACT_AND_CORNERS", "model_arm", "box_members", "box_corners",
           "error_axis", "error_sweeps", "model_error_run", "run_members",
           "summarise_members"]

#: The parameters a model error acts on: Young's modulus, viscosity, density, tip load.
ERROR_PARAMETERS = ("young", "viscosity", "density", "tip_force")


def _check_errors(errors, who, parameters=ERROR_PARAMETERS):
    if not hasattr(errors, "keys"):
        raise TypeError(f"{who}: errors must be a mapping of parameter names to relative "
                        f"errors, got {type(errors).__name__}")
    unknown = sorted(set(errors) - set(parameters))
    if unknown:
        raise ValueError(f"{who}: errors names unknown parameters {unknown}; expected some "
                         f"of {list(parameters)}")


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


def _check_box(box, who, parameters=ERROR_PARAMETERS):
    _check_errors(box, who, parameters)
    bad = {k: v for k, v in box.items() if not (isinstance(v, (int, float)) and v >= 0)}
    if bad:
        raise ValueError(f"{who}: the box's half-widths must be numbers >= 0, got {bad}")


def box_corners(box, *, parameters=ERROR_PARAMETERS) -> list[tuple[str, dict]]:
    """The ``2^k`` corners of a box of relative errors.

    **Arguments:** ``box``: ``{parameter: half-width}`` (``k`` of ``parameters``, by
    default :data:`ERROR_PARAMETERS`; the actuated experiments' add ``offset_scale``).

    **Returns:** ``[(name, {parameter: +-half-width})]``, ``name`` = ``"corner "`` and
    one sign per parameter in the box's order (``"corner +-++"``), all plus first.
    """
    _check_box(box, "box_corners", parameters)
    out = []
    for signs in itertools.product((1, -1), repeat=len(box)):
        name = "corner " + "".join("+-"[s < 0] for s in signs)
        out.append((name, {k: s * d for (k, d), s in zip(box.items(), signs)}))
    return out


def box_members(box, groups=("nominal", "singles", "corners"), *,
                parameters=ERROR_PARAMETERS) -> list[tuple[str, dict]]:
    """Members of a box of relative errors, by group.

    **Arguments:** ``box``: ``{parameter: half-width}``; ``groups``: some of
    ``"nominal"`` (the exact model), ``"singles"`` (each parameter at +- its half-width,
    the others exact) and ``"corners"`` (:func:`box_corners`); ``parameters``: the
    names the box may hold (default :data:`ERROR_PARAMETERS`).

    **Returns:** ``[(name, {parameter: relative error})]`` (every parameter of the box
    in each), in the order nominal, singles, corners.
    """
    _check_box(box, "box_members", parameters)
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
        out += box_corners(box, parameters=parameters)
    return out


#: The name of :func:`error_sweeps`' batch of the exact model and the box's corners.
EXACT_AND_CORNERS = "exact_and_corners"


def error_axis(values: int, span: float = 0.2) -> np.ndarray:
    """``values`` relative errors from ``-span`` to ``+span`` (rounded to 12 digits, no
    ``-0.0``)."""
    if not (isinstance(values, int) and values >= 1):
        raise ValueError(f"error_axis: values must be an integer >= 1, got {values!r}")
    return np.round(np.linspace(-span, span, values), 12) + 0.0


def error_sweeps(values: int, box, *, span: float = 0.2, corners: bool = True) -> dict:
    """The batches of a robustness map: ``{name: {parameter: errors}}``.

    One batch per parameter of ``box`` (:func:`error_axis` except 0, the others exact)
    and :data:`EXACT_AND_CORNERS`: the exact model (all 0, first) and, with ``corners``,
    the ``2^k`` corners of ``box`` (``{parameter: half-width}``; row-major, the last
    parameter fastest, minus first). The exact run is shared by every parameter's curve.
    """
    _check_box(box, "error_sweeps")
    d = error_axis(values, span)
    d = d[d != 0.0]
    names = list(box)
    sets = {}
    for p in names:
        if d.size:
            sets[p] = {q: (d if q == p else np.zeros_like(d)) for q in names}
    if corners:
        mesh = np.meshgrid(*[np.array([-box[p], box[p]], float) for p in names], indexing="ij")
        corner = {p: m.reshape(-1) for p, m in zip(names, mesh)}
    else:
        corner = {p: np.zeros(0) for p in names}
    sets[EXACT_AND_CORNERS] = {p: np.concatenate([[0.0], corner[p]]) for p in names}
    return sets


def model_error_run(plant, reference, pieces: int, errors, make_controller, *, floor=0.0,
                    **settings):
    """One run of ``plant`` under a controller that has a wrong model of it (pure JAX,
    never raises: a vmapped or swept member).

    **Arguments:** ``plant``: the true arm; ``reference``; ``pieces``, ``errors``: the
    model, :func:`model_arm`; ``make_controller``: ``model -> controller`` (a controller
    that designs its gains on a model designs them on this one); ``floor``: the
    predicted noise floor for the settling rule (:func:`~soro_spt.analysis.metrics`; 0
    without noise); ``settings``: :func:`soro_spt.simulate`'s keywords (``t1``,
    ``hold``, ``noise``, ``delay``, ...).

    **Returns:** :func:`~soro_spt.analysis.metrics` and ``status``, ``failure_time``,
    ``steps`` (integrator steps), ``max_steps_per_period``, ``peak_error`` (the largest
    ``max_i |q_i - q^d_i|``).
    """
    model = model_arm(pieces, errors)
    sol = simulate(plant, make_controller(model), reference, model=model, throw=False,
                   **settings)
    return dict(metrics(sol, reference, floor=floor), status=sol.status,
                failure_time=sol.failure_time,
                steps=jnp.sum(sol.num_steps), max_steps_per_period=jnp.max(sol.num_steps),
                peak_error=jnp.max(measures.strain_error(sol, reference)))


def run_members(run_member, members, *, progress=None) -> list[dict]:
    """Model-error members one after another through one compiled program.

    **Arguments:** ``run_member``: ``errors -> {name: scalar}`` in pure JAX (e.g. a
    :func:`model_error_run`), compiled once for every member (the errors are traced);
    ``members``: ``(name, errors)`` pairs with the same keys (:func:`box_members`);
    ``progress``: called with each row as it is done (``None``: nothing).

    **Returns:** one row per member: ``member``, ``errors``, then ``run_member``'s
    numbers as Python numbers (``status`` an int; a non-finite number ``None``).

    One member at a time rather than one vmapped batch: the program, and its progress,
    are a member's; a batch holds every member in memory until the slowest ends.
    """
    members = list(members)
    if not members:
        raise ValueError("run_members: members must be a non-empty sequence of (name, errors)")
    keys = set(members[0][1])
    for name, errors in members:
        if set(errors) != keys:
            raise ValueError(f"run_members: every member must have the errors {sorted(keys)}, "
                             f"got {sorted(errors)} for {name!r}")
    run = eqx.filter_jit(run_member)
    rows = []
    for name, errors in members:
        out = jax.block_until_ready(run({k: jnp.asarray(float(v)) for k, v in errors.items()}))
        row = dict(member=name, errors=dict(errors))
        for k, v in out.items():
            v = np.asarray(v).item()
            row[k] = int(v) if k == "status" else finite_or_none(v)
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows


def summarise_members(rows, parameters) -> list[dict]:
    """Per controller and parameter of a robustness map's rows: members, failures,
    settled runs, the final error at the extremes and at 0, the worst final error and
    the peak torque among the runs that did not fail.

    **Arguments:** ``rows``: dicts with ``controller``, ``parameter`` (one of
    ``parameters`` or ``"corner"``), ``errors`` (``{parameter: d}``), ``status``,
    ``final_error``, ``settling_time``, ``peak_torque`` (``None`` for missing).
    """
    out = []
    groups = {}
    for r in rows:
        groups.setdefault((r["controller"], r["parameter"]), []).append(r)
    for (c, p), rs in groups.items():
        if p == "corner":
            total = [sum(r["errors"][q] for q in parameters) for r in rs]
            lo, hi, zero = rs[total.index(min(total))], rs[total.index(max(total))], None
        else:
            rs = sorted(rs, key=lambda r: r["errors"][p])
            lo, hi = rs[0], rs[-1]
            zero = next((r for r in rs if r["errors"][p] == 0.0), None)
        ok = [r["final_error"] for r in rs if r["status"] == 0 and r["final_error"] is not None]
        out.append(dict(controller=c, parameter=p, members=len(rs),
                        failed=sum(r["status"] != 0 for r in rs),
                        settled=sum(r["settling_time"] is not None for r in rs),
                        final_lo=lo["final_error"], final_hi=hi["final_error"],
                        final_0=None if zero is None else zero["final_error"],
                        worst=max(ok) if ok else None,
                        peak=max((r["peak_torque"] for r in rs if r["status"] == 0
                                  and r["peak_torque"] is not None), default=None)))
    return out
