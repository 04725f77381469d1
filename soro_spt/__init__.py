"""soro_spt: fast PCS Cosserat dynamics and singular-perturbation strain regulation in JAX."""

from .arm import Arm as Arm
from .arm import dcm_arm as dcm_arm
from .arm import paper_arm as paper_arm
from .arm import rest_strain as rest_strain
from .energies import energy as energy
from .forward_inverse import forward_dynamics as forward_dynamics
from .forward_inverse import inverse_dynamics as inverse_dynamics
from .energies import kinetic_energy as kinetic_energy
from .dynamics import mass_and_forces as mass_and_forces
from .dynamics import mass_matrix as mass_matrix
from .dynamics import noncontrol_forces as noncontrol_forces
from .energies import potential_energy as potential_energy
from .kinematics import backbone as backbone
from .kinematics import tip_pose as tip_pose
from .statics import equilibrium as equilibrium

__version__ = "0.1.0"
from .partition import Partition as Partition
from .partition import blocks as blocks
from .partition import merge as merge
from .partition import perturbation_ratio as perturbation_ratio
from .partition import split as split
from .control import FastBackstepping as FastBackstepping
from .control import SetPoint as SetPoint
from .control import SlowBackstepping as SlowBackstepping
from .control import SPTController as SPTController
from .control import Trajectory as Trajectory
from .control import Controller as Controller
from .control import PDController as PDController
from .control import ComputedTorqueController as ComputedTorqueController
from .control import RobustStrainRegulator as RobustStrainRegulator
from .control import ScheduledStrainRegulator as ScheduledStrainRegulator
from .terms import ModelTerms as ModelTerms
from .simulate import Noise as Noise
from .simulate import SimulationError as SimulationError
from .simulate import Solution as Solution
from .simulate import raise_if_failed as raise_if_failed
from .simulate import simulate as simulate
from .simulate import simulate_pd as simulate_pd
from .simulate import simulate_spt as simulate_spt
from .simulate import stiff_solver as stiff_solver
from .simulate import ViscoelasticSplit as ViscoelasticSplit
from .measures import cost as cost
from .measures import final_error as final_error
from .measures import settling_time as settling_time
from .measures import strain_error as strain_error
