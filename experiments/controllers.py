"""The controllers the experiments compare, by name (``--controller NAME``).

Each maker takes a configuration of :mod:`experiments.paper` (pieces, fast, kp, kd,
strain) and returns a :class:`soro_spt.control.Controller` for its arm:

- ``spt``: the paper's two-rate composite backstepping law (``SPTController``);
- ``pd``: the compensated single-layer PD baseline (``PDController``), gains kp, kd;
- ``ct``: single-rate computed torque with SPT's poles (``ComputedTorqueController``):
  gains kp, kd of the fast template (default the configuration's), ``tau`` of the slow
  law (default 1), ``fast_tau`` a fixed fast time scale (default: ``eps`` per sample);
- ``robust``: the two-rate PD+ with integral action (``RobustStrainRegulator.shaped``),
  gains ``omega`` (6 rad/s), ``zeta`` (1), ``gravity_margin`` (0.5), ``ki`` (1 /s, both
  layers; or ``ki_fast``, ``ki_slow``), designed on ``model`` (the controller's arm,
  default the configuration's paper arm) at the configuration's set point; design
  variants ``feedforward_rate`` ("fast" / "slow"), ``damping`` ("sample" / "target"),
  ``coupled`` (1 / 0); ``ramp`` (s, default 0: none; the configuration's
  ``robust_gains`` may set it) approaches the set point over a path with ``Kp`` scheduled
  on the path's inertia (``ScheduledStrainRegulator.shaped``).

``INITIAL_GAINS``: starting gains for tuning the controllers whose gains are not
``kp``, ``kd``. Derivations: docs/controllers.md; measurements: docs/table1.md,
docs/robustness.md, docs/sampled_data.md and docs/which_controller.md.
"""

from __future__ import annotations

import math

__all__ = ["CONTROLLERS", "GAINS", "INITIAL_GAINS", "ROBUST_DEFAULTS", "check_gains", "make"]

#: The robust regulator's default gains (docs/controllers.md, "A robust two-rate strain regulator").
ROBUST_DEFAULTS = dict(omega=6.0, zeta=1.0, gravity_margin=0.5, ki=1.0)
INITIAL_GAINS = {"robust": dict(ROBUST_DEFAULTS)}
#: ``shape_from`` of the robust regulator: its inertia shaping at the set point
#: ("target") or at the set point and the straight rod the experiments start from
#: ("start": ``RobustStrainRegulator.shaped(..., q_from=rest strain)``).
SHAPE_FROM = ("target", "start")


def _spt(config, partition, **gains):
    import soro_spt

    kp, kd = gains.get("kp", config["kp"]), gains.get("kd", config["kd"])
    slow = soro_spt.SlowBackstepping(tau=gains.get("tau", 1.0))
    return soro_spt.SPTController(partition, soro_spt.FastBackstepping(kp, kd), slow)


def _pd(config, partition, **gains):
    import soro_spt

    return soro_spt.PDController(gains.get("kp", config["kp"]), gains.get("kd", config["kd"]))


def _ct(config, partition, **gains):
    import soro_spt

    kp, kd = gains.get("kp", config["kp"]), gains.get("kd", config["kd"])
    slow = soro_spt.SlowBackstepping(tau=gains.get("tau", 1.0))
    return soro_spt.ComputedTorqueController(partition, soro_spt.FastBackstepping(kp, kd), slow,
                                             tau=gains.get("fast_tau"))


def _robust(config, partition, model=None, **gains):
    import soro_spt

    if "strain" not in config:
        raise ValueError("the robust regulator needs the configuration's set point "
                         "(config['strain']) to shape its gains")
    g = {**ROBUST_DEFAULTS, **config.get("robust_gains", {}), **gains}
    if "coupled" in g:
        g["coupled"] = bool(g["coupled"])
    ki = g.pop("ki")
    g.setdefault("ki_fast", ki)
    g.setdefault("ki_slow", ki)
    model = soro_spt.paper_arm(config["pieces"]) if model is None else model
    q_d = soro_spt.SetPoint.uniform(config["pieces"], config["strain"]).q
    ramp = g.pop("ramp", 0.0)
    if ramp:
        if g.pop("shape_from", "target") != "target" or g.pop("damping", "sample") != "sample":
            raise ValueError("the robust controller with a ramp schedules its gains along the "
                             "path: shape_from must be 'target' and damping 'sample'")
        return soro_spt.ScheduledStrainRegulator.shaped(partition, model, q_d, ramp=ramp, **g)
    q_from = soro_spt.rest_strain(model) if g.pop("shape_from", "target") == "start" else None
    return soro_spt.RobustStrainRegulator.shaped(partition, model, q_d, q_from=q_from, **g)


CONTROLLERS = {"spt": _spt, "pd": _pd, "ct": _ct, "robust": _robust}


#: The range of each numeric gain (:func:`check_gains`): the controllers' own checks,
#: made before compiling, also for gains that a traced member would get.
RANGES = {"kp": "> 0", "kd": "> 0", "tau": "> 0", "fast_tau": "> 0", "omega": "> 0",
          "zeta": ">= 0", "gravity_margin": ">= 0", "ki": ">= 0", "ki_fast": ">= 0",
          "ki_slow": ">= 0"}

#: The gains (keyword arguments of :func:`make`) each controller takes.
GAINS = {"spt": ("kp", "kd", "tau"), "pd": ("kp", "kd"), "ct": ("kp", "kd", "tau", "fast_tau"),
         "robust": (*ROBUST_DEFAULTS, "ki_fast", "ki_slow", "feedforward_rate", "damping",
                    "coupled", "shape_from", "ramp")}


def _choices():
    """The robust regulator's design choices by name: the values each may take."""
    from soro_spt.control.robust import DAMPING, FEEDFORWARD_RATES

    return {"feedforward_rate": FEEDFORWARD_RATES, "damping": DAMPING, "shape_from": SHAPE_FROM}


def check_gains(name: str, gains: dict) -> None:
    """``ValueError`` unless ``name`` is a controller and ``gains`` are its gains, each a
    number or (a design choice) one of its values; cheap: call it before compiling."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {name!r}")
    unknown = sorted(set(gains) - set(GAINS[name]))
    if unknown:
        raise ValueError(f"the {name} controller's gains are {', '.join(sorted(GAINS[name]))}; "
                         f"got {unknown[0]!r}")
    choices = _choices() if name == "robust" else {}
    for key, value in gains.items():
        if key in choices:
            if value not in choices[key]:
                raise ValueError(f"the {name} controller's {key} must be one of "
                                 f"{choices[key]}, got {value!r}")
        elif isinstance(value, str):
            raise ValueError(f"the {name} controller's {key} must be a number, got {value!r}")
    ramp = gains.get("ramp", 0.0)
    if name == "robust" and not (isinstance(ramp, (int, float)) and ramp >= 0):
        raise ValueError(f"the robust controller's ramp must be a duration >= 0 s (0: no "
                         f"path), got {ramp!r}")
    for key, value in gains.items():  # gains given as numbers (a traced member's are not)
        bound = RANGES.get(key)
        if bound and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not (math.isfinite(value) and (value > 0 if bound == "> 0" else value >= 0)):
                raise ValueError(f"the {name} controller's {key} must be a finite number "
                                 f"{bound}, got {value!r}")


def make(name: str, config: dict, partition, *, model=None, **gains):
    """The controller ``name`` for ``config`` (gains default to the configuration's, and
    are checked by :func:`check_gains`; ``robust`` also takes ``model=``, the arm its gains
    are designed on)."""
    check_gains(name, gains)
    extra = {} if model is None else dict(model=model)
    return CONTROLLERS[name](config, partition, **extra, **gains)
