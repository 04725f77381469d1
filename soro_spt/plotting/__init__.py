"""Figures of closed-loop runs (matplotlib; imported only by experiments, never by numerics).

Every function writes one PNG and returns its path.
"""

from .common import (CURVATURE_RATE_UNIT, CURVATURE_UNIT, ERROR_LABEL, FAILED_COLOR,
                     STRAIN_LABELS, STRETCH_RATE_UNIT, STRETCH_UNIT, figure, pyplot, save_figure)
from .actuation import box_outcomes, effort_histories, reachable_workspace, run_snapshots
from .comparisons import gain_heatmaps, wall_time_points
from .histories import error_histories, lyapunov_histories, run_error_histories, strain_histories
from .maps import radius_label, spectral_radius_map
from .robustness import robustness_maps
from .shapes import backbone_snapshots
from .tuning import tuning_history

__all__ = ["box_outcomes", "effort_histories", "reachable_workspace", "CURVATURE_RATE_UNIT", "CURVATURE_UNIT", "ERROR_LABEL", "FAILED_COLOR", "STRAIN_LABELS",
           "STRETCH_RATE_UNIT", "STRETCH_UNIT", "backbone_snapshots", "error_histories",
           "figure", "gain_heatmaps", "lyapunov_histories", "pyplot", "radius_label",
           "robustness_maps", "run_error_histories", "run_snapshots", "save_figure",
           "spectral_radius_map", "strain_histories", "tuning_history", "wall_time_points"]
