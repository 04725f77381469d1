"""Analyses of closed-loop runs: the sampled loop linearised at its equilibrium (with a
measurement delay, and its noise floor under white measurement noise), runs continued
until they settle, the measures every experiment reports, model-error boxes, a
check of a cost's derivatives against central differences, and the studies of noise and
delay together.

Above :mod:`soro_spt.simulate` and :mod:`soro_spt.measures`, below the programs
(``experiments/``): what a program computes besides parsing and printing lives here.
"""

from .estimates import estimated_controllers
from .actuated import (
    ACTUATED_BOX,
    ACTUATED_PARAMETERS,
    TIP_LIMIT,
    TIP_REACHED,
    actuated_batch,
    actuated_controllers,
    target_reached,
    actuated_metrics,
    actuated_model,
    actuated_targets,
    actuator_controllers,
    random_efforts,
    reachable_targets,
    scaled_offsets,
    tip_targets,
    workspace_tips,
)
from .gradients import GradientCheck, GradientMismatch, check_gradient
from .linearise import PeriodMap, period_map, spectral_radius
from .noise import NoiseFloor, discrete_lyapunov, floor_of, noise_floor, stationary_covariance
from .sensor import Sensed
from .metrics import (
    SETTLING_BAND,
    SETTLING_MIN_DWELL,
    SETTLING_FLOOR_FACTOR,
    evaluation_weights,
    finite_or_none,
    metrics,
    peak_strain,
    peak_torque,
    plant_deviation,
    run_row,
    settling_time,
    stationary_error,
    steps_to,
    time_to,
    wall_to,
)
from .extrapolate import LinearModes, continuous_modes, linear_settling, wall_per_simulated_second
from .model_error import (
    ERROR_PARAMETERS,
    EXACT_AND_CORNERS,
    box_corners,
    box_members,
    error_axis,
    error_sweeps,
    model_arm,
    model_error_run,
    run_members,
    summarise_members,
)
from .runs import join, restarted, simulate_until
from .noise_delay import (
    NoiseDelayLoop,
    noise_delay_box,
    noise_delay_floor,
    noise_delay_growth,
    noise_delay_table,
)

__all__ = [
    "ACTUATED_BOX",
    "ACTUATED_PARAMETERS",
    "TIP_LIMIT",
    "TIP_REACHED",
    "actuated_batch",
    "actuated_controllers",
    "target_reached",
    "estimated_controllers",
    "actuated_metrics",
    "actuated_model",
    "actuated_targets",
    "actuator_controllers",
    "random_efforts",
    "reachable_targets",
    "scaled_offsets",
    "tip_targets",
    "workspace_tips",
    "check_gradient",
    "GradientCheck",
    "GradientMismatch",
    "PeriodMap",
    "period_map",
    "spectral_radius",
    "Sensed",
    "NoiseFloor",
    "noise_floor",
    "floor_of",
    "stationary_covariance",
    "discrete_lyapunov",
    "SETTLING_BAND",
    "SETTLING_MIN_DWELL",
    "SETTLING_FLOOR_FACTOR",
    "settling_time",
    "peak_torque",
    "metrics",
    "run_row",
    "evaluation_weights",
    "time_to",
    "wall_to",
    "steps_to",
    "stationary_error",
    "peak_strain",
    "LinearModes",
    "continuous_modes",
    "linear_settling",
    "wall_per_simulated_second",
    "ERROR_PARAMETERS",
    "model_arm",
    "box_members",
    "box_corners",
    "EXACT_AND_CORNERS",
    "error_axis",
    "error_sweeps",
    "model_error_run",
    "run_members",
    "summarise_members",
    "simulate_until",
    "join",
    "restarted",
    "NoiseDelayLoop",
    "noise_delay_table",
    "noise_delay_growth",
    "noise_delay_floor",
    "noise_delay_box",
]
