"""The small SPT closed loop that the sweep and gradient tests share (2 pieces, 1 s):
``import _small_loop`` (pytest puts ``tests/`` on the path)."""

from soro_spt import paper_arm
from soro_spt.control import SetPoint
from soro_spt.partition import Partition

PIECES, FAST = 2, 1
RUN = dict(t1=1.0, h_fast=0.01, slow_every=5, rtol=1e-8, atol=1e-10, max_steps=16)
PAPER_GAINS = {"kp": 5.0, "kd": 0.5, "tau": 1.0}
STRAIN = [0.0, 0.0, 0.0, 1.0, 0.5, 0.0]


def setup():
    """``(arm, partition, reference)`` of the small loop."""
    return (paper_arm(PIECES), Partition.proximal(PIECES, FAST),
            SetPoint.uniform(PIECES, STRAIN))
