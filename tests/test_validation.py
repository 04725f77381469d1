"""The validation studies (:mod:`soro_spt.oracles.validation`) on small cases.

The full tables are ``python -m experiments.validate_model`` (docs/model.md, "Validation");
here each study runs at its cheapest and its result is held to what the theory says.
"""

import pytest

from soro_spt.oracles import validation
from soro_spt.oracles.cases import cantilever_arm, pcs_prediction


def test_quadrature_error_falls_with_the_points():
    study = validation.quadrature_study(bends=(1.0,), points=(2, 6))
    assert study["points"] == [2, 6] and study["reference_points"] == validation.REFERENCE_POINTS
    (label,) = study["cases"]
    for name, k6 in (("M", 1e-12), ("qdd", 1e-8)):  # measured 7.4e-14 / 4.9e-10 at K = 6
        e2, e6 = study[name][label]
        assert e6 < k6 and e6 < 1e-3 * e2, (name, e2, e6)


@pytest.mark.slow
def test_paper_grids_are_second_order_and_the_fast_path_matches_the_oracle():
    claim = validation.paper_claim(num_pieces=1)  # ~25 s: mostly the oracle's compilation
    coarse, fine, code = claim["trapezoid_13"], claim["trapezoid_41"], claim["gauss_6_code"]
    for name in ("M", "qdd"):
        # Second-order rule: (40 / 12)^2 = 11 between the grids (measured 11.1, 10.7).
        assert 8 < coarse[name] / fine[name] < 15, (name, coarse[name], fine[name])
    # The fast path at its default K against the independent oracle (3e-12 / 6e-10).
    assert code["M"] < 1e-10 and code["qdd"] < 1e-8, code


def test_cantilever_is_the_linear_pcs_deflection_and_second_order():
    table = validation.cantilever_table((1, 2))
    for row in table["rows"]:
        # Linear PCS, exact up to the geometric nonlinearity (deflection / L)^2 ~ 2e-8.
        assert row["pcs_linear"] == pytest.approx(pcs_prediction(cantilever_arm(row["N"])))
        assert abs(row["deflection"] / row["pcs_linear"] - 1) < 1e-7, row
        assert row["rel_error"] < 0 and row["residual"] < 1e-10
    assert "order" not in table["rows"][0]
    assert table["rows"][1]["order"] == pytest.approx(2.0, abs=0.01)


def test_large_deflection_converges_to_the_elastica():
    table = validation.large_deflection_table((1, 2))
    assert table["load_parameter"] == pytest.approx(4.63, abs=0.005)
    first, second = table["rows"]
    # Measured: |dp| 2.98e-1, 7.29e-2 m; orders 2.03 (position), 2.33 (rotation).
    assert second["position_error"] < first["position_error"] / 3
    assert 1.8 < second["order"] < 2.6 and 1.8 < second["rotation_order"] < 2.6
    assert second["relative_error"] == pytest.approx(second["position_error"] / table["length"])


def test_energy_drift_shrinks_with_the_tolerance():
    study = validation.energy_drift((1e-6, 1e-9), t1=0.5)
    loose, tight = study["rows"]
    assert tight["drift"] < 1e-2 * loose["drift"] and loose["drift"] < 1e-4
    assert tight["steps"] > loose["steps"]
    assert loose["E0"] == tight["E0"] and loose["T_max"] > 0


def test_programs_follow_the_configuration():
    quick = dict(cantilever=(1, 2), large_deflection=(1, 2), equilibrium_case=False,
                 paper_claim=False, points=(6,))
    labels = [label for label, _ in validation.programs(quick)]
    assert labels == ["equilibrium N=1", "equilibrium N=2", "energy", "M, qdd N=3 K=6",
                      f"M, qdd N=3 K={validation.REFERENCE_POINTS}"]
    full = dict(quick, equilibrium_case=True, paper_claim=True, points=tuple(range(1, 9)),
                cantilever=(1, 2, 4, 8, 16), large_deflection=(1, 2, 4, 8, 16))
    assert len(validation.programs(full)) == 28  # the full run's count (docs/model.md)
