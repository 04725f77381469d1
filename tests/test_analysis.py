"""soro_spt.analysis: metrics on constructed runs, joined runs, model-error boxes, the
linearised period map (closed form on the small arm), input checks."""

import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt
from soro_spt import analysis
from soro_spt.control import SetPoint
from soro_spt.simulate import Solution

import helpers


def _solution(ts, q, u=None, status=0, steps=None, held=None, failure_time=np.nan):
    ts, q = np.asarray(ts, float), np.asarray(q, float)
    n = ts.size - 1
    u = np.zeros((n, q.shape[1])) if u is None else np.asarray(u, float)
    steps = np.ones(n, int) if steps is None else np.asarray(steps)
    nan = jnp.full(q.shape[1], jnp.nan)
    return Solution(ts=jnp.asarray(ts), q=jnp.asarray(q), qd=jnp.zeros_like(jnp.asarray(q)),
                    u=jnp.asarray(u), num_steps=jnp.asarray(steps), status=jnp.asarray(status),
                    failure_time=jnp.asarray(failure_time), failure_q=nan, failure_qd=nan,
                    held=held)


ARM = soro_spt.paper_arm(1)
REF = SetPoint.uniform(1, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0])


def _decaying(t_settle, t_end=10.0, dt=0.5):
    """q_4 from 0 to the set point 1: error 1 until ``t_settle``, 0.01 after (inside 2 %)."""
    ts = np.arange(0.0, t_end + dt / 2, dt)
    q = np.zeros((ts.size, 6))
    q[:, 3] = np.where(ts < t_settle, 0.0, 0.99)
    return ts, q


def test_metrics_of_a_constructed_run():
    ts, q = _decaying(3.0)
    u = np.zeros((ts.size - 1, 6))
    u[4, 2] = -7.5
    u[5, 1] = np.nan  # a non-finite sample is not the peak
    m = analysis.metrics(_solution(ts, q, u), REF)
    assert float(m["settling_time"]) == 3.0
    assert float(m["final_error"]) == pytest.approx(0.01)
    assert float(m["peak_torque"]) == 7.5
    # the dwell: settled at 9 s, 1 s before the end, is not settling under the 2 s rule
    late = _solution(*_decaying(9.0))
    assert np.isnan(float(analysis.settling_time(late, REF)))
    assert float(analysis.settling_time(late, REF, min_dwell=0.5)) == 9.0
    # a failed run: no settling, no final error
    failed = analysis.metrics(_solution(ts, q, u, status=2), REF)
    assert np.isnan(float(failed["settling_time"])) and np.isnan(float(failed["final_error"]))


def test_plant_deviation_of_constructed_runs():
    ts, q = _decaying(3.0)
    other = q.copy()
    other[3, 3] += 0.25   # off between slow samples (slow_every 2: samples 0, 2, 4, ...)
    other[4, 1] -= 0.1    # off at a slow sample
    other[-1, 0] += 0.05  # off at the end
    d = analysis.plant_deviation(_solution(ts, q), _solution(ts, other), 2)
    assert d["max_abs_strain_deviation"] == pytest.approx(0.25)
    assert d["max_abs_deviation_at_slow_samples"] == pytest.approx(0.1)
    assert d["final_deviation"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="plant_deviation: the runs must share their time grid"):
        analysis.plant_deviation(_solution(ts, q), _solution(ts[:-1], q[:-1]), 2)
    with pytest.raises(ValueError, match="slow_every must be an integer >= 1, got 0"):
        analysis.plant_deviation(_solution(ts, q), _solution(ts, q), 0)


def test_run_row_and_time_to():
    ts, q = _decaying(3.0)
    steps = np.where(ts[:-1] < 3.0, 4, 0)  # all the work before settling
    sol = _solution(ts, q, steps=steps)
    row = analysis.run_row(sol, REF, 1.5, 10.0, controller="pd")
    assert list(row)[0] == "controller"
    assert row["settling_time"] == 3.0 and row["status"] == 0
    assert row["integrator_steps"] == int(steps.sum()) and row["periods"] == ts.size - 1
    # evaluation weights 2 + 6 steps: before 3 s 6 periods of 26, after 14 of 2
    assert row["wall_time"] == pytest.approx(10.0 * 6 * 26 / (6 * 26 + 14 * 2))
    assert analysis.time_to(sol, None, 10.0) is None
    never = analysis.run_row(_solution(*_decaying(20.0)), REF)
    assert never["settling_time"] is None and never["wall_time"] is None


def test_metrics_input_checks():
    with pytest.raises(TypeError, match="sol must be a soro_spt.Solution"):
        analysis.metrics(object(), REF)
    with pytest.raises(ValueError, match=r"band must be a number in \(0, 1\)"):
        analysis.settling_time(_solution(*_decaying(3.0)), REF, band=2.0)


def test_stationary_error_and_peak_strain_of_a_constructed_run():
    ts = np.arange(0.0, 10.25, 0.5)
    q = np.zeros((ts.size, 12))
    q[:, 3] = q[:, 9] = 1.0  # both pieces at the set point of REF2 ...
    q[:, 9] += np.where(ts >= 4.0, 0.01 * np.cos(ts), 0.3)  # ... but the second piece's nu_x
    q[7, 1] = -0.2  # kappa_y of the first piece, at 3.5 s
    q[15, 6] = 0.05  # kappa_x of the second piece, at 7.5 s
    sol = _solution(ts, q)
    ref2 = SetPoint.uniform(2, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    e = np.maximum(np.abs(0.01 * np.cos(ts)), np.abs(q[:, :3]).max(1))
    e[15] = max(e[15], 0.05)
    out = analysis.stationary_error(sol, ref2, after=4.0)
    assert out["mean_error"] == pytest.approx(e[ts >= 4.0].mean())
    assert out["largest_error"] == pytest.approx(e[ts >= 4.0].max())
    assert analysis.stationary_error(sol, ref2, after=0.0)["largest_error"] == pytest.approx(0.3)
    assert analysis.peak_strain(sol, (0, 1)) == (pytest.approx(0.2), 3.5)
    assert analysis.peak_strain(sol, 0) == (pytest.approx(0.05), 7.5)
    assert analysis.peak_strain(sol, (3,)) == (pytest.approx(1.3), 0.0)
    with pytest.raises(ValueError, match=r"after must be a time in \[0, 10\) s"):
        analysis.stationary_error(sol, ref2, after=10.0)
    with pytest.raises(ValueError, match="components must be strain indices in 0..5"):
        analysis.peak_strain(sol, (6,))


def test_run_members_compiles_once_and_converts_the_numbers():
    traces = []

    def member(errors):
        traces.append(1)
        fail = errors["young"] > 0.1
        return dict(status=jnp.where(fail, 2, 0), final_error=jnp.where(fail, jnp.nan,
                                                                          errors["density"]),
                    peak=2.0 * errors["young"])

    members = analysis.box_members(dict(young=0.2, density=0.1), ("nominal", "corners"))
    seen = []
    rows = analysis.run_members(member, members, progress=seen.append)
    assert len(traces) == 1 and seen == rows and len(rows) == 5
    for (name, errors), row in zip(members, rows):
        assert row["member"] == name and row["errors"] == errors
        assert type(row["status"]) is int and row["peak"] == pytest.approx(2 * errors["young"])
        assert row["final_error"] == (None if errors["young"] > 0.1
                                      else pytest.approx(errors["density"]))
    with pytest.raises(ValueError, match="every member must have the errors"):
        analysis.run_members(member, [("a", dict(young=0.0)), ("b", dict(density=0.0))])


def test_join_offsets_times_and_keeps_the_first_failure():
    ts = np.array([0.0, 1.0, 2.0])
    a = _solution(ts, np.arange(18.0).reshape(3, 6), steps=[1, 2])
    b = _solution(ts, np.arange(12.0, 30.0).reshape(3, 6), steps=[3, 4], status=1,
                  failure_time=1.0, held="last")
    j = analysis.join([a, b])
    np.testing.assert_array_equal(np.asarray(j.ts), [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(np.asarray(j.q), np.arange(30.0).reshape(5, 6))
    np.testing.assert_array_equal(np.asarray(j.num_steps), [1, 2, 3, 4])
    assert np.asarray(j.u).shape == (4, 6)
    assert int(j.status) == 1 and float(j.failure_time) == 3.0 and j.held == "last"
    with pytest.raises(TypeError, match="non-empty sequence"):
        analysis.join([])


def test_simulate_until_joined_equals_one_long_run():
    """Two 0.5 s runs, the second continuing from the first's end, equal one 1 s run
    (the same loop; only the first step of the continuation differs, far below 1e-6)."""
    arm, partition, ref = helpers.setup()
    ctrl = soro_spt.PDController(5.0, 0.5)
    run = dict(h_fast=0.01, slow_every=5, rtol=1e-8, atol=1e-10)
    joined, parts = analysis.simulate_until(arm, ctrl, ref, t1=0.5, confirm=1e9, cap=1.0,
                                            **run)
    assert len(parts) == 2
    one = soro_spt.simulate(arm, ctrl, ref, t1=1.0, **run)
    np.testing.assert_allclose(np.asarray(joined.ts), np.asarray(one.ts), atol=1e-12)
    np.testing.assert_allclose(np.asarray(joined.q), np.asarray(one.q), atol=1e-6)
    np.testing.assert_allclose(np.asarray(joined.u), np.asarray(one.u), atol=1e-4)
    assert float(analysis.metrics(joined, ref)["final_error"]) == pytest.approx(
        float(analysis.metrics(one, ref)["final_error"]), rel=1e-5)
    with pytest.raises(ValueError, match="confirm must be a number >= 0"):
        analysis.simulate_until(arm, ctrl, ref, t1=0.5, confirm=-1.0)


def test_box_corners_and_members():
    box = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)
    corners = analysis.box_corners(box)
    assert len(corners) == 2 ** 4
    assert len({n for n, _ in corners}) == 16
    assert corners[0] == ("corner ++++", box)
    for name, d in corners:
        signs = name.split()[1]
        assert d == {k: (v if s == "+" else -v) for (k, v), s in zip(box.items(), signs)}
    members = analysis.box_members(box)
    assert len(members) == 1 + 8 + 16 and members[0] == ("exact", dict.fromkeys(box, 0.0))
    assert ("density -10%", dict(young=0.0, viscosity=0.0, density=-0.1, tip_force=0.0)) \
        in members
    assert len(analysis.box_corners(dict(young=0.1))) == 2
    with pytest.raises(ValueError, match="unknown parameters"):
        analysis.box_corners(dict(mass=0.1))
    with pytest.raises(ValueError, match="groups must be some of"):
        analysis.box_members(box, ("all",))


def test_model_arm_parameters():
    nominal = soro_spt.paper_arm(3)
    arm = analysis.model_arm(3, dict(young=0.2, density=-0.1, tip_force=0.5))
    assert float(arm.young) == pytest.approx(float(nominal.young) * 1.2)
    assert float(arm.density) == pytest.approx(float(nominal.density) * 0.9)
    assert float(arm.viscosity) == pytest.approx(float(nominal.viscosity))
    np.testing.assert_allclose(np.asarray(arm.tip_force), 1.5 * np.asarray(nominal.tip_force))
    with pytest.raises(ValueError, match="pieces must be a positive integer"):
        analysis.model_arm(0, {})
    with pytest.raises(TypeError, match="errors must be a mapping"):
        analysis.model_arm(3, [0.1])


def test_model_arm_scales_one_parameter_each():
    errors = dict(young=0.1, viscosity=-0.2, density=0.05, tip_force=-0.1)
    model = analysis.model_arm(6, errors)
    nominal = soro_spt.paper_arm(6)
    assert float(model.young) == pytest.approx(110e3 * 1.1, rel=1e-15)
    assert float(model.viscosity) == pytest.approx(3e3 * 0.8, rel=1e-15)
    assert float(model.density) == pytest.approx(2000.0 * 1.05, rel=1e-15)
    np.testing.assert_allclose(np.asarray(model.tip_force), [0.0, 9.0, 0.0], rtol=1e-15)
    # everything else is the plant's
    assert float(model.radius) == float(nominal.radius)
    assert float(model.fluid_density) == float(nominal.fluid_density)
    np.testing.assert_array_equal(np.asarray(model.gravity), np.asarray(nominal.gravity))


def test_period_map_input_checks():
    arm, partition, ref = helpers.setup()
    ctrl = soro_spt.PDController(5.0, 0.5)
    with pytest.raises(ValueError, match="h_fast must be a number > 0"):
        analysis.period_map(arm, ctrl, ref, h_fast=0.0)
    with pytest.raises(ValueError, match="slow_every must be an integer >= 1"):
        analysis.period_map(arm, ctrl, ref, h_fast=0.01, slow_every=0)
    with pytest.raises(ValueError, match=r"\['t1'\] are set by the linearisation"):
        analysis.period_map(arm, ctrl, ref, h_fast=0.01, t1=1.0)
    with pytest.raises(TypeError, match="controller must be"):
        analysis.period_map(arm, "pd", ref, h_fast=0.01)
    with pytest.raises(ValueError, match="square matrix"):
        analysis.spectral_radius(np.ones((2, 3)))
    assert analysis.spectral_radius(np.diag([0.5, -2.0])) == (2.0, -2.0 + 0j)


@pytest.mark.slow
def test_period_map_spt_acceleration_hold_is_the_sampled_design():
    """Targets held, exact model, small arm: the slow piece is the sampled double
    integrator e'' = -2 e' - e with the acceleration held for h_s = 0.1 s, whose poles are
    the roots of l^2 - 1.795 l + 0.805 (0.92 and 0.875); the fast loop's are smaller."""
    arm, partition, ref = helpers.setup()
    ctrl = soro_spt.SPTController(partition, soro_spt.FastBackstepping(5.0, 0.5),
                                  soro_spt.SlowBackstepping(tau=1.0))
    pm = analysis.period_map(arm, ctrl, ref, h_fast=0.01, slow_every=10)
    assert pm.residual < 1e-9
    poles = np.roots([1.0, -1.795, 0.805])
    assert pm.spectral_radius == pytest.approx(poles.max(), abs=1e-9)
    ev = np.abs(np.linalg.eigvals(pm.jacobian))
    assert np.isclose(ev, poles.min(), atol=1e-8).any()


def test_the_actuated_box_has_its_offset_members():
    """The actuated experiments' box (five parameters, the tendon offsets among them):
    1 + 2 x 5 + 2^5 members, each with every parameter; the arm's box refuses the
    offsets (a name it cannot apply)."""
    box, names = analysis.ACTUATED_BOX, analysis.ACTUATED_PARAMETERS
    members = analysis.box_members(box, parameters=names)
    assert len(members) == 1 + 2 * len(box) + 2 ** len(box) == 43
    assert all(set(e) == set(box) for _, e in members)
    assert ("offset_scale -10%", dict.fromkeys(box, 0.0) | {"offset_scale": -0.1}) in members
    assert {e["offset_scale"] for _, e in members if _.startswith("corner")} == {0.1, -0.1}
    with pytest.raises(ValueError, match=r"unknown parameters \['offset_scale'\]"):
        analysis.box_members(box)
