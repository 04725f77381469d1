"""The paper's configurations, defined once: experiments 1 and 2 and Table 1.

Arm: ``soro_spt.paper_arm`` (2 m, r = 0.1 m, E = 110 kPa, underwater, 10 N tip load
along base +y). Partition: the first ``fast`` (proximal) pieces fast. Set point: the
same strain on every piece, from the straight rod at rest.
"""

from __future__ import annotations

import math

__all__ = ["EXPERIMENT_1", "EXPERIMENT_2", "TABLE_1", "PAPER_TABLE_1_TIMES", "controller", "setup"]

#: Experiment 1: two-axis strain regulation, 6 pieces (4 fast / 2 slow), Kp = 5, Kd = 0.5.
EXPERIMENT_1 = dict(pieces=6, fast=4, kp=5.0, kd=0.5, strain=(0.0, 0.0, 0.0, 1.0, 0.5, 0.0),
                    t1=10.0, h_fast=0.01, slow_every=10)
#: Experiment 2: five-axis strain regulation, 10 pieces (6 fast / 4 slow), Kp = 10, Kd = 2.
#: ``robust_gains``: the robust regulator approaches this set point over an 8 s path with
#: its stiffness scheduled on the path's inertia (``ScheduledStrainRegulator``; with the
#: set point's gains alone it diverges here with torques held: docs/robustness.md,
#: "Experiment 2: the set point's gains fail at the default rates").
EXPERIMENT_2 = dict(pieces=10, fast=6, kp=10.0, kd=2.0,
                    strain=(0.0, math.pi / 3, math.pi, 0.85, 0.5, math.pi / 4),
                    t1=10.0, h_fast=0.01, slow_every=10, robust_gains=dict(ramp=8.0))
#: Table 1 rows: (pieces, fast, slow); gains and set point of experiment 1.
TABLE_1 = ((6, 4, 2), (8, 5, 3), (10, 7, 3))
#: Table 1 of the paper (A100 GPU), time to steady state in seconds: (SPT, PD).
PAPER_TABLE_1_TIMES = {(6, 4, 2): (18.01 * 60, 51.46 * 3600), (8, 5, 3): (30.87 * 60, 68.29 * 3600),
                       (10, 7, 3): (32.39 * 60, 107.43 * 3600)}


def setup(config: dict, **arm_overrides):
    """``(arm, partition, reference)`` of a configuration (imports the library)."""
    import soro_spt

    arm = soro_spt.paper_arm(config["pieces"], **arm_overrides)
    partition = soro_spt.Partition.proximal(config["pieces"], config["fast"])
    return arm, partition, soro_spt.SetPoint.uniform(config["pieces"], config["strain"])


def controller(name: str, config: dict, partition, *, model=None, **gains):
    """The registry's controller ``name`` (``soro_spt.control.registry.make``) with the
    configuration's gains (``kp``, ``kd``, ``robust_gains``) as defaults and its set point;
    ``gains`` override them. ``model``: the arm a law that designs its gains on a model
    designs them on (default the configuration's paper arm); the other laws have no model
    of their own and do not take it (their model error is the run's ``model_arm``)."""
    import soro_spt
    from soro_spt.control import registry

    entry = registry.entry(name)
    defaults = dict(kp=config["kp"], kd=config["kd"], **config.get("robust_gains", {}))
    extra = {}
    if entry.designs_on_model:
        if "strain" not in config:
            raise ValueError(f"the {name} controller needs the configuration's set point "
                             "(config['strain']) to shape its gains")
        extra = dict(model=soro_spt.paper_arm(config["pieces"]) if model is None else model,
                     set_point=soro_spt.SetPoint.uniform(config["pieces"], config["strain"]))
    return registry.make(name, partition, defaults=defaults, **extra, **gains)
