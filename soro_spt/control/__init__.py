r"""Strain-regulation controllers under one sampled-controller protocol.

- :mod:`~soro_spt.control.protocol`: :class:`Controller`, what the simulator calls;
- :mod:`~soro_spt.control.references`: :class:`SetPoint`, :class:`Trajectory`;
- :mod:`~soro_spt.control.gains`: scalar / diagonal / SPD matrix gains;
- :mod:`~soro_spt.control.backstepping`: the backstepping template and the fast and
  slow subsystem gains;
- :mod:`~soro_spt.control.spt`: :class:`SPTController`, the paper's two-rate law;
- :mod:`~soro_spt.control.pd`: :class:`PDController`, the single-layer baseline;
- :mod:`~soro_spt.control.computed_torque`: :class:`ComputedTorqueController`, single-rate
  computed torque with SPT's poles;
- :mod:`~soro_spt.control.robust`: :class:`RobustStrainRegulator`, two-rate PD+ with
  integral action that keeps the arm's elastic and viscous forces;
- :mod:`~soro_spt.control.shaping`: the model terms its inertia-shaped gains come from;
- :mod:`~soro_spt.control.scheduled`: :class:`ScheduledStrainRegulator`, the same law
  along a ramp to the set point, its stiffness scheduled on the ramp's inertia;
- :mod:`~soro_spt.control.actuator_pid`: :class:`ActuatorPID`, :class:`EnergyShaping`:
  laws that command a few bounded actuators (tendons, chambers) in their own coordinates;
- :mod:`~soro_spt.control.actuator_lqr`: :class:`ActuatorLQR`, a digital LQR of the
  actuated, sampled linearisation at the target;
- :mod:`~soro_spt.control.allocation`: :class:`Allocated`, a full-force law's command
  mapped to the actuators' efforts;
- :mod:`~soro_spt.control.registry`: the full-force laws by name, their gains, defaults
  and declared properties (``make("robust", partition, set_point=, model=)``).

Gains are array leaves (``jax.vmap``/``jax.grad`` reach them); build batches with
``eqx.filter_vmap`` over the constructors. Derivations: docs/controllers.md.
"""

from .actuator_pid import ActuatorHeld as ActuatorHeld
from .actuator_pid import ActuatorPID as ActuatorPID
from .actuator_pid import EnergyShaping as EnergyShaping
from .actuator_lqr import ActuatorLQR as ActuatorLQR
from .allocation import Allocated as Allocated
from .backstepping import FastBackstepping as FastBackstepping
from .backstepping import SlowBackstepping as SlowBackstepping
from .backstepping import backstepping_acceleration as backstepping_acceleration
from .backstepping import backstepping_dissipation as backstepping_dissipation
from .backstepping import backstepping_lyapunov as backstepping_lyapunov
from .computed_torque import ComputedTorqueController as ComputedTorqueController
from .computed_torque import ComputedTorqueHeld as ComputedTorqueHeld
from .estimated import Estimated as Estimated
from .pd import PDController as PDController
from .pd import gravity_and_tip as gravity_and_tip
from .protocol import Controller as Controller
from .protocol import LinearFeedback as LinearFeedback
from .references import SetPoint as SetPoint
from .robust import RobustHeld as RobustHeld
from .robust import RobustStrainRegulator as RobustStrainRegulator
from .references import Trajectory as Trajectory
from .scheduled import ScheduledHeld as ScheduledHeld
from .scheduled import ScheduledStrainRegulator as ScheduledStrainRegulator
from .references import check_reference as check_reference
from .references import tracking_errors as tracking_errors
from .spt import SPTController as SPTController
from .spt import SPTHeld as SPTHeld
