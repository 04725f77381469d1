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
  ``coupled`` (1 / 0).

``INITIAL_GAINS``: starting gains for tuning the controllers whose gains are not
``kp``, ``kd``. Derivations and measurements: docs/controllers.md.
"""

from __future__ import annotations

__all__ = ["CONTROLLERS", "INITIAL_GAINS", "ROBUST_DEFAULTS", "make"]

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

    allowed = set(ROBUST_DEFAULTS) | {"ki_fast", "ki_slow", "feedforward_rate", "damping",
                                      "coupled", "shape_from"}
    unknown = sorted(set(gains) - allowed)
    if unknown:
        raise ValueError(f"the robust regulator's gains are {', '.join(sorted(allowed))}; "
                         f"got {unknown[0]!r}")
    if "strain" not in config:
        raise ValueError("the robust regulator needs the configuration's set point "
                         "(config['strain']) to shape its gains")
    g = dict(ROBUST_DEFAULTS, **gains)
    if "coupled" in g:
        g["coupled"] = bool(g["coupled"])
    ki = g.pop("ki")
    g.setdefault("ki_fast", ki)
    g.setdefault("ki_slow", ki)
    model = soro_spt.paper_arm(config["pieces"]) if model is None else model
    q_d = soro_spt.SetPoint.uniform(config["pieces"], config["strain"]).q
    shape_from = g.pop("shape_from", "target")
    if shape_from not in SHAPE_FROM:
        raise ValueError(f"the robust regulator's shape_from must be one of {SHAPE_FROM}, "
                         f"got {shape_from!r}")
    q_from = soro_spt.rest_strain(model) if shape_from == "start" else None
    return soro_spt.RobustStrainRegulator.shaped(partition, model, q_d, q_from=q_from, **g)


CONTROLLERS = {"spt": _spt, "pd": _pd, "ct": _ct, "robust": _robust}


def make(name: str, config: dict, partition, **gains):
    """The controller ``name`` for ``config`` (gains default to the configuration's;
    ``robust`` also takes ``model=``, the arm its gains are designed on)."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {name!r}")
    return CONTROLLERS[name](config, partition, **gains)
