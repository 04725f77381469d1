"""The controllers the experiments compare, by name (``--controller NAME``).

Each maker takes a configuration of :mod:`experiments.paper` (pieces, fast, kp, kd)
and returns a :class:`soro_spt.control.Controller` for its arm:

- ``spt``: the paper's two-rate composite backstepping law (``SPTController``);
- ``pd``: the compensated single-layer PD baseline (``PDController``), gains kp, kd.
"""

from __future__ import annotations

__all__ = ["CONTROLLERS", "make"]


def _spt(config, partition, **gains):
    import soro_spt

    kp, kd = gains.get("kp", config["kp"]), gains.get("kd", config["kd"])
    slow = soro_spt.SlowBackstepping(tau=gains.get("tau", 1.0))
    return soro_spt.SPTController(partition, soro_spt.FastBackstepping(kp, kd), slow)


def _pd(config, partition, **gains):
    import soro_spt

    return soro_spt.PDController(gains.get("kp", config["kp"]), gains.get("kd", config["kd"]))


CONTROLLERS = {"spt": _spt, "pd": _pd}


def make(name: str, config: dict, partition, **gains):
    """The controller ``name`` for ``config`` (gains default to the configuration's)."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {name!r}")
    return CONTROLLERS[name](config, partition, **gains)
