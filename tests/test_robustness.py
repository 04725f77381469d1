"""The robustness maps' library pieces: the model-error batches, the shared chunk size,
the summary and the controller digest (the command line's help and a tiny run, whose
members are soro_spt.analysis.model_error_run: tests/test_experiments.py)."""

import numpy as np
import pytest

from soro_spt.analysis import EXACT_AND_CORNERS, error_axis, error_sweeps, summarise_members
from soro_spt.sweep import shared_chunk_size, tree_digest

PARAMETERS = ("young", "viscosity", "density", "tip_force")
CORNERS = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)


def test_error_axis():
    assert error_axis(3).tolist() == [-0.2, 0.0, 0.2]
    axis = error_axis(17)
    assert axis.size == 17 and axis.min() == -0.2 and axis.max() == 0.2 and 0.0 in axis
    assert not np.any(np.signbit(axis[axis == 0.0]))  # no -0.0
    with pytest.raises(ValueError, match="values"):
        error_axis(0)


def test_parameter_sets_and_chunks():
    sets = error_sweeps(17, CORNERS)
    assert set(sets) == set(PARAMETERS) | {EXACT_AND_CORNERS}
    d = sets["young"]["young"]
    # 0 is run once, in the exact-and-corners sweep, and shared by every curve
    assert d.size == 16 and d.min() == -0.2 and d.max() == 0.2 and 0.0 not in d
    assert not np.any(sets["young"]["density"])
    box = np.stack([sets[EXACT_AND_CORNERS][p] for p in PARAMETERS], 1)
    assert box.shape == (17, 4) and not np.any(box[0])
    corners = box[1:]
    assert len({tuple(np.sign(c)) for c in corners}) == 16
    np.testing.assert_allclose(np.abs(corners), [[0.2, 0.2, 0.1, 0.1]] * 16)
    assert error_sweeps(3, CORNERS, corners=False)[EXACT_AND_CORNERS]["young"].tolist() == [0.0]
    # one chunk shape for all sweeps of a controller, a multiple of the devices
    assert shared_chunk_size([16, 16, 16, 16, 17], 2) == 2
    assert shared_chunk_size([16], 2) == 8
    assert shared_chunk_size([5, 5, 5, 5, 16], 2) % 2 == 0
    with pytest.raises(ValueError, match="sizes"):
        shared_chunk_size([], 2)


def test_summary_of_members():
    def row(parameter, d, status=0, final=1.0, settle=2.0, peak=3.0, controller="pd"):
        errors = dict.fromkeys(PARAMETERS, 0.0)
        if parameter != "corner":
            errors[parameter] = d
        else:
            errors = dict(zip(PARAMETERS, d))
        return dict(controller=controller, parameter=parameter, errors=errors, status=status,
                    final_error=final, settling_time=settle, peak_torque=peak)

    rows = [row("young", -0.2, final=5.0), row("young", 0.0, final=1.0),
            row("young", 0.2, status=1, final=None, settle=None, peak=None),
            row("corner", (-0.2, -0.2, -0.1, -0.1), final=7.0),
            row("corner", (0.2, 0.2, 0.1, 0.1), final=8.0, peak=9.0)]
    young, corner = summarise_members(rows, PARAMETERS)
    assert young == dict(controller="pd", parameter="young", members=3, failed=1, settled=2,
                         final_lo=5.0, final_hi=None, final_0=1.0, worst=5.0, peak=3.0)
    assert corner["final_lo"] == 7.0 and corner["final_hi"] == 8.0 and corner["final_0"] is None
    assert corner["peak"] == 9.0 and corner["members"] == 2


def test_controller_digest_changes_with_its_values():
    import soro_spt as S

    a, b = S.PDController(5.0, 0.5), S.PDController(5.0, 0.6)
    assert tree_digest(a) == tree_digest(S.PDController(5.0, 0.5)) != tree_digest(b)
    assert len(tree_digest(a)) == 16
