r"""The full-force controllers by name: what each takes, its defaults, and how to build it.

One :class:`ControllerEntry` per law (``CONTROLLERS``): the gains :func:`make` accepts,
their defaults and ranges, the design choices and their values, and two declared
properties that programs act on instead of testing names:

- ``designs_on_model``: the law computes its gains from an arm model (``model=``): a
  model-error study gives it the *controller's* (wrong) arm;
- ``keeps_plant``: the law leaves the plant's elastic and viscous forces in the loop
  (a stiff closed loop: an implicit solver pays) instead of cancelling them.

The laws:

- ``spt``: the paper's two-rate composite backstepping law (:class:`SPTController`),
  gains ``kp``, ``kd`` of the fast template, ``tau`` of the slow law;
- ``pd``: the compensated single-layer PD baseline (:class:`PDController`), ``kp``, ``kd``;
- ``ct``: single-rate computed torque with SPT's poles (:class:`ComputedTorqueController`):
  ``kp``, ``kd``, ``tau`` as SPT's, ``fast_tau`` a fixed fast time scale (default: ``eps``
  per sample);
- ``robust``: the two-rate PD+ with integral action (:meth:`RobustStrainRegulator.shaped`),
  ``omega`` (rad/s), ``zeta``, ``gravity_margin``, ``ki`` (1/s, both layers; or ``ki_fast``,
  ``ki_slow``), designed on ``model`` at the set point; design choices ``feedforward_rate``,
  ``damping``, ``coupled`` (1/0), ``shape_from`` ("target": the set point's inertia;
  "start": also the straight rod's); ``ramp`` (s, 0: none) approaches the set point over
  a path with ``Kp`` scheduled on the path's inertia (:class:`ScheduledStrainRegulator`).

Defaults of ``kp``, ``kd``, ``tau`` are experiment 1's (5, 0.5, 1); :func:`make`'s
``defaults=`` overrides them (e.g. a configuration's gains), keyword gains override both.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

from .robust import DAMPING, FEEDFORWARD_RATES

__all__ = ["CONTROLLERS", "ControllerEntry", "ROBUST_DEFAULTS", "SHAPE_FROM", "check_gains",
           "entry", "make", "names"]

#: The robust regulator's default gains (docs/controllers.md, "A robust two-rate strain
#: regulator").
ROBUST_DEFAULTS = dict(omega=6.0, zeta=1.0, gravity_margin=0.5, ki=1.0)
#: ``shape_from`` of the robust regulator: its inertia shaping at the set point ("target")
#: or at the set point and the straight rod ("start").
SHAPE_FROM = ("target", "start")
#: Experiment 1's gains: the defaults of SPT, PD and computed torque.
_PAPER_GAINS = dict(kp=5.0, kd=0.5, tau=1.0)
#: The range of each numeric gain (checked before compiling, also for the gains a traced
#: member would get).
RANGES = {"kp": "> 0", "kd": "> 0", "tau": "> 0", "fast_tau": "> 0", "omega": "> 0",
          "zeta": ">= 0", "gravity_margin": ">= 0", "ki": ">= 0", "ki_fast": ">= 0",
          "ki_slow": ">= 0", "ramp": ">= 0"}


@dataclasses.dataclass(frozen=True)
class ControllerEntry:
    """One law of the registry (module docstring).

    ``gains``: the keyword gains :func:`make` accepts; ``defaults``: the values used
    when neither ``defaults=`` nor a keyword gives one (gains without a default are
    optional); ``tuned``: the gains a tuner starts from (their defaults); ``choices``:
    the design choices and the values each may take; ``build(partition, set_point,
    model, gains)``: the controller.
    """

    name: str
    gains: tuple[str, ...]
    defaults: Mapping[str, float]
    tuned: tuple[str, ...]
    designs_on_model: bool
    keeps_plant: bool
    build: Callable
    choices: Mapping[str, tuple] = dataclasses.field(default_factory=dict)

    @property
    def tuning_start(self) -> dict:
        """The gains a tuner starts from: the defaults of ``tuned``."""
        return {k: self.defaults[k] for k in self.tuned}


def _slow(g):
    from .backstepping import SlowBackstepping

    return SlowBackstepping(tau=g["tau"])


def _spt(partition, set_point, model, g):
    from .backstepping import FastBackstepping
    from .spt import SPTController

    return SPTController(partition, FastBackstepping(g["kp"], g["kd"]), _slow(g))


def _pd(partition, set_point, model, g):
    from .pd import PDController

    return PDController(g["kp"], g["kd"])


def _ct(partition, set_point, model, g):
    from .backstepping import FastBackstepping
    from .computed_torque import ComputedTorqueController

    return ComputedTorqueController(partition, FastBackstepping(g["kp"], g["kd"]), _slow(g),
                                    tau=g.get("fast_tau"))


def _robust(partition, set_point, model, g):
    from ..arm import rest_strain
    from .robust import RobustStrainRegulator
    from .scheduled import ScheduledStrainRegulator

    g = dict(g)
    if "coupled" in g:
        g["coupled"] = bool(g["coupled"])
    ki = g.pop("ki")
    g.setdefault("ki_fast", ki)
    g.setdefault("ki_slow", ki)
    ramp = g.pop("ramp", 0.0)
    shape_from = g.pop("shape_from", "target")
    if ramp:
        if shape_from != "target" or g.get("damping", "sample") != "sample":
            raise ValueError("the robust controller with a ramp schedules its gains along the "
                             "path: shape_from must be 'target' and damping 'sample'")
        g.pop("damping", None)
        return ScheduledStrainRegulator.shaped(partition, model, set_point.q, ramp=ramp, **g)
    q_from = rest_strain(model) if shape_from == "start" else None
    return RobustStrainRegulator.shaped(partition, model, set_point.q, q_from=q_from, **g)


CONTROLLERS: dict[str, ControllerEntry] = {
    "spt": ControllerEntry("spt", ("kp", "kd", "tau"), dict(_PAPER_GAINS), ("kp", "kd"),
                           designs_on_model=False, keeps_plant=False, build=_spt),
    "pd": ControllerEntry("pd", ("kp", "kd"), dict(kp=5.0, kd=0.5), ("kp", "kd"),
                          designs_on_model=False, keeps_plant=True, build=_pd),
    "ct": ControllerEntry("ct", ("kp", "kd", "tau", "fast_tau"), dict(_PAPER_GAINS),
                          ("kp", "kd"), designs_on_model=False, keeps_plant=False, build=_ct),
    "robust": ControllerEntry(
        "robust", (*ROBUST_DEFAULTS, "ki_fast", "ki_slow", "feedforward_rate", "damping",
                   "coupled", "shape_from", "ramp"),
        dict(ROBUST_DEFAULTS), tuple(ROBUST_DEFAULTS), designs_on_model=True,
        keeps_plant=True, build=_robust,
        choices=dict(feedforward_rate=FEEDFORWARD_RATES, damping=DAMPING,
                     shape_from=SHAPE_FROM)),
}


def names() -> list[str]:
    """The registered controllers' names, in the order of registration."""
    return list(CONTROLLERS)


def entry(name: str) -> ControllerEntry:
    """The entry of ``name``; ``ValueError`` naming the choices otherwise."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {names()}, got {name!r}")
    return CONTROLLERS[name]


def check_gains(name: str, gains: Mapping) -> None:
    """``ValueError`` unless ``name`` is a controller and ``gains`` are its gains, each a
    number in its range or (a design choice) one of its values; cheap: call it before
    compiling. Gains that are not Python numbers (a traced member's) are not range-checked."""
    e = entry(name)
    unknown = sorted(set(gains) - set(e.gains))
    if unknown:
        raise ValueError(f"the {name} controller's gains are {', '.join(sorted(e.gains))}; "
                         f"got {unknown[0]!r}")
    for key, value in gains.items():
        if key in e.choices:
            if value not in e.choices[key]:
                raise ValueError(f"the {name} controller's {key} must be one of "
                                 f"{e.choices[key]}, got {value!r}")
            continue
        if isinstance(value, str):
            raise ValueError(f"the {name} controller's {key} must be a number, got {value!r}")
        bound = RANGES.get(key)
        if bound and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not (math.isfinite(value) and (value > 0 if bound == "> 0" else value >= 0)):
                what = ("a duration >= 0 s (0: no path)" if key == "ramp"
                        else f"a finite number {bound}")
                raise ValueError(f"the {name} controller's {key} must be {what}, "
                                 f"got {value!r}")


def make(name: str, partition, *, set_point=None, model=None, defaults: Mapping | None = None,
         **gains):
    """The controller ``name`` on ``partition``.

    ``gains`` (checked by :func:`check_gains`) override ``defaults`` (only the entries
    that are this controller's gains are used, so one mapping can serve every law),
    which override the entry's own. A law that ``designs_on_model`` needs ``model`` (the
    arm its gains are computed from) and ``set_point`` (a :class:`SetPoint`); giving
    ``model`` to one that does not is an error, not a silent no-op.
    """
    e = entry(name)
    check_gains(name, gains)
    if e.designs_on_model:
        if model is None or set_point is None:
            raise ValueError(f"the {name} controller designs its gains on a model at the set "
                             f"point: give model= (an Arm) and set_point= (a SetPoint)")
    elif model is not None:
        raise ValueError(f"the {name} controller does not design its gains on a model; "
                         f"model= is for those that do "
                         f"({', '.join(n for n in names() if CONTROLLERS[n].designs_on_model)})")
    given = {k: v for k, v in (defaults or {}).items() if k in e.gains}
    check_gains(name, given)
    return e.build(partition, set_point, model, {**e.defaults, **given, **gains})
