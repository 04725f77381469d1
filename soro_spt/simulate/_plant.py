r"""The plant's vector fields: the full PCS dynamics, and one block row of the paper's
decomposed scheme (either subsystem, the other frozen).

The command is either held (``args["u"]``, ``hold="torque"``) or the controller's law
re-formed at the current state from its own model (``args["controller"]``,
``args["held"]``, ``args["model"]``; ``hold="acceleration"``), limited by the drive
(``args["drive"]``, :mod:`soro_spt.simulate._drive`), which also turns it into the
generalised force at the plant's state (the command itself, or ``B(q) a`` of the
actuators' efforts). Everything traced travels in ``args`` (diffrax
differentiates through it); the fields close over static choices only.
"""

from __future__ import annotations

from ..dynamics import solve_mass
from ..partition import blocks, merge, split
from ..terms import ModelTerms

__all__ = ["force", "full_field", "block_row_field"]


def force(plant: ModelTerms, args):
    """The generalised force acting on the plant at the state of ``plant``."""
    drive = args["drive"]
    if "u" in args:
        return drive.force(plant.arm, plant.q, args["u"])
    model = args["model"]
    terms = plant if model is None else ModelTerms(model, plant.q, plant.qd)
    u = args["controller"].torque(terms, plant.q, plant.qd, args["held"])
    return drive.force(plant.arm, plant.q, drive.limit(u))


def full_field(t, y, args):
    """``y' = (qd, M^{-1}(s + u))`` of the full plant ``args["arm"]``."""
    plant = ModelTerms(args["arm"], *y)
    return y[1], plant.accelerations(force(plant, args))


def block_row_field(partition, fast: bool):
    """One block row, the other subsystem frozen at ``args["frozen"]``:

    - fast: ``H_f qdd_f = s_f + u_f - H_fs qdd_s^hold``;
    - slow: ``H_s qdd_s = s_s + u_s - H_sf qdd_f^hold``;

    ``args["coupling"]`` is the other subsystem's held acceleration.
    """
    side = 0 if fast else 1

    def field(t, y, args):
        (q_a, qd_a), (q_b, qd_b) = y, args["frozen"]
        pair = (lambda a, b: merge(partition, a, b)) if fast else (lambda a, b: merge(partition, b, a))
        plant = ModelTerms(args["arm"], pair(q_a, q_b), pair(qd_a, qd_b))
        u = split(partition, force(plant, args))[side]
        M, s = plant.mass_and_forces()
        b = blocks(partition, M)
        H, H_other = (b.H_f, b.H_fs) if fast else (b.H_s, b.H_sf)
        return qd_a, solve_mass(H, split(partition, s)[side] + u - H_other @ args["coupling"])

    return field
