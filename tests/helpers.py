"""What the tests share (``import helpers``: pytest puts ``tests/`` on the path).

- the small SPT closed loop that the sweep, gradient and analysis tests run (2 pieces,
  1 fast, 1 s): :func:`setup`, ``RUN``, ``PAPER_GAINS``, ``STRAIN``;
- :func:`random_state`: a bent, sheared, moving state of an arm;
- every controller: :func:`full_force_controllers` (the registry's laws on the small
  arm) and :func:`actuated_controllers` (the laws that command a few tendons), for the
  protocol tests that run over all of them (tests/test_protocol.py).
"""

from soro_spt import paper_arm
from soro_spt.control import SetPoint, registry
from soro_spt.partition import Partition

PIECES, FAST = 2, 1
RUN = dict(t1=1.0, h_fast=0.01, slow_every=5, rtol=1e-8, atol=1e-10, max_steps=16)
PAPER_GAINS = {"kp": 5.0, "kd": 0.5, "tau": 1.0}
STRAIN = [0.0, 0.0, 0.0, 1.0, 0.5, 0.0]


def setup():
    """``(arm, partition, reference)`` of the small loop."""
    return (paper_arm(PIECES), Partition.proximal(PIECES, FAST),
            SetPoint.uniform(PIECES, STRAIN))


def random_state(arm, bend=1.0, seed=0):
    """``(q, qd)``: every piece bent by ``bend`` rad about a random axis, 10 % shear and
    stretch, random rates (:func:`soro_spt.oracles.cases.bent_state`)."""
    from soro_spt.oracles.cases import bent_state

    return bent_state(arm, bend, seed)


def full_force_controllers(**gains_by_name) -> dict:
    """Every registered law on the small arm, ``name -> controller`` (a law that
    designs its gains on a model designs them on the small arm at ``STRAIN``);
    ``gains_by_name``: ``name=dict(gain=value)`` overrides."""
    arm, partition, ref = setup()
    out = {}
    for name in registry.names():
        extra = (dict(model=arm, set_point=ref) if registry.entry(name).designs_on_model
                 else {})
        out[name] = registry.make(name, partition, **extra, **gains_by_name.get(name, {}))
    return out


def actuated_setup():
    """``(arm, actuation)``: the small arm with 3 tendons over both pieces."""
    from soro_spt import tendon_arm

    return tendon_arm(PIECES, sections=1, per_section=3)


def actuated_controllers() -> dict:
    """The laws that command the tendons of :func:`actuated_setup`, with their default
    gains, and the registry's laws allocated to them, ``name -> controller``."""
    from soro_spt.analysis.actuated import actuator_controllers

    arm, act = actuated_setup()
    return actuator_controllers(arm, act, full_force=full_force_controllers())
