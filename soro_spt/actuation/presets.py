r"""Preset actuated arms: the paper's arm with tendons or with pneumatic chambers.

The arm is split into ``sections`` consecutive groups of pieces (as even as the piece
count allows). Every actuator starts at the base; those of section ``s`` end at the
section's last piece, so they run through every section before it too. Inside a section
the actuators sit ``360 / per_section`` degrees apart at radius ``offset_ratio * r``;
section ``s`` is turned by ``s / sections`` of that spacing, so no two actuators share a
routing.
"""

from __future__ import annotations

import math

import numpy as np

from ..arm import Arm, paper_arm
from .actuation import Actuation
from .actuators import Chamber, Tendon

__all__ = ["tendon_arm", "chamber_arm", "section_ends"]


def _integer(name, value, minimum):
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def section_ends(num_pieces: int, sections: int) -> tuple[int, ...]:
    """The last piece of each section (``sections`` groups of consecutive pieces)."""
    num_pieces = _integer("num_pieces", num_pieces, 1)
    sections = _integer("sections", sections, 1)
    if sections > num_pieces:
        raise ValueError(f"sections must be <= num_pieces ({num_pieces}), got {sections}")
    return tuple(int(round((s + 1) * num_pieces / sections)) - 1 for s in range(sections))


def _layout(arm: Arm, sections, per_section, offset_ratio):
    per_section = _integer("per_section", per_section, 1)
    if not (isinstance(offset_ratio, (int, float)) and math.isfinite(offset_ratio)
            and 0 < offset_ratio < 1):
        raise ValueError(f"offset_ratio must be a number in (0, 1) (a fraction of the radius), "
                         f"got {offset_ratio!r}")
    radius = float(arm.radius) * offset_ratio
    spacing = 2 * math.pi / per_section
    out = []
    for s, last in enumerate(section_ends(arm.num_pieces, sections)):
        for k in range(per_section):
            angle = k * spacing + s * spacing / sections
            out.append(((radius * math.cos(angle), radius * math.sin(angle)), last))
    return out


def tendon_arm(num_pieces: int = 6, *, sections: int = 2, per_section: int = 4,
               offset_ratio: float = 0.8, upper=None, **arm_overrides) -> tuple[Arm, Actuation]:
    """``(arm, actuation)``: :func:`~soro_spt.paper_arm` with ``sections * per_section``
    tendons (module docstring), tensions in ``[0, upper]`` (default unbounded above)."""
    arm = paper_arm(num_pieces, **arm_overrides)
    tendons = [Tendon(offset, pieces=(0, last))
               for offset, last in _layout(arm, sections, per_section, offset_ratio)]
    return arm, Actuation(tendons, upper=upper)


def chamber_arm(num_pieces: int = 6, *, sections: int = 2, per_section: int = 3,
                offset_ratio: float = 0.5, area_ratio: float = 0.0625, upper=None,
                **arm_overrides) -> tuple[Arm, Actuation]:
    """``(arm, actuation)``: :func:`~soro_spt.paper_arm` with ``sections * per_section``
    chambers (module docstring), each of effective area ``area_ratio * pi r^2``
    (default: a chamber of a quarter of the arm's radius), pressures in ``[0, upper]``."""
    if not (isinstance(area_ratio, (int, float)) and math.isfinite(area_ratio)
            and 0 < area_ratio < 1):
        raise ValueError(f"area_ratio must be a number in (0, 1) (a fraction of the section's "
                         f"area), got {area_ratio!r}")
    arm = paper_arm(num_pieces, **arm_overrides)
    area = area_ratio * float(arm.area)
    chambers = [Chamber(offset, area, pieces=(0, last))
                for offset, last in _layout(arm, sections, per_section, offset_ratio)]
    return arm, Actuation(chambers, upper=upper)
