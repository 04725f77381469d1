"""The noise-and-delay studies of soro_spt.analysis.noise_delay (experiments.noise_delay's
algorithms) on the small 2-piece loop (helpers.setup: a planar set point under a load in
the plane), the robust regulator designed on the controller's model, 0.5 s runs."""

import numpy as np
import pytest

import soro_spt
from soro_spt import analysis
from soro_spt.control import Estimated, registry

import helpers

T1 = 0.5
RUN = dict(h_fast=helpers.RUN["h_fast"], slow_every=helpers.RUN["slow_every"], t1=T1,
           rtol=1e-6, atol=1e-8, max_steps=64)


def _loop(**kw):
    arm, partition, ref = helpers.setup()

    def regulator(model):
        return registry.make("robust", partition, model=model, set_point=ref)

    kw = dict(dict(RUN, noise=(1e-4, 1e-3), noise_seed=3, delay=0.01,
                   estimator=dict(acceleration_std=10.0, disturbance_std=1.0)), **kw)
    return analysis.NoiseDelayLoop(arm, ref, regulator, **kw)


def test_the_loop_keeps_its_settings_and_builds_its_noise():
    loop = _loop(floor=2e-3)
    assert loop.settings == dict(h_fast=0.01, slow_every=5, hold="torque", rtol=1e-6,
                                 atol=1e-8, max_steps=64)
    assert (loop.t1, loop.delay, loop.floor, loop.noise_std) == (T1, 0.01, 2e-3, (1e-4, 1e-3))
    noise = loop.noise(0.5)
    assert isinstance(noise, soro_spt.Noise)
    np.testing.assert_allclose([noise.q_std, noise.qd_std], [5e-5, 5e-4])
    with pytest.raises(TypeError, match="regulator must be a function model -> controller"):
        analysis.NoiseDelayLoop(*helpers.setup()[::2], object(), **RUN)


def test_the_estimator_takes_its_keywords_substeps_first():
    arm, _, ref = helpers.setup()
    more = Estimated.substeps_for(arm, ref, 0.01) + 1
    est = _loop().estimated(arm, substeps=more)
    assert isinstance(est, Estimated) and est.substeps == more and est.delay == 1
    assert _loop(estimator=dict(substeps=more)).estimated(arm, substeps=1).substeps == more


def test_growth_unperturbed_run_stays_planar_and_the_seeded_one_does_not():
    loop = _loop()
    shown = []
    rows = analysis.noise_delay_growth(loop, helpers.setup()[0], seed=0, eps=(1e-4,),
                                       progress=shown.append)
    assert shown == rows
    assert [(r["delay"], r["eps"]) for r in rows] == [(0.0, 0.0), (0.0, 1e-4), (0.01, 0.0),
                                                      (0.01, 1e-4)]
    for r in rows:
        assert r["status"] == 0 and r["horizon"] == pytest.approx(T1)
        assert r["peak_error"] > 0 and r["peak_out_of_plane_time"] is not None
    # zero by symmetry but for round-off, unperturbed; the seeded strains out of the plane
    for plain, seeded in ((rows[0], rows[1]), (rows[2], rows[3])):
        assert plain["peak_out_of_plane"] < 1e-12 < 1e-6 < seeded["peak_out_of_plane"]
    # the in-plane run barely notices the perturbation
    assert rows[1]["final_error"] == pytest.approx(rows[0]["final_error"], rel=1e-2)


@pytest.mark.slow
def test_box_rows_one_per_member_with_the_stiffest_members_substeps():
    loop = _loop(floor=1e-3)
    box = dict(young=0.2)
    shown = []
    rows, seconds = analysis.noise_delay_box(loop, box, ("nominal", "singles"),
                                             progress=shown.append)
    names = [n for n, _ in analysis.box_members(box, ("nominal", "singles"))]
    assert [r["member"] for r in rows] == names == ["exact", "young +20%", "young -20%"]
    assert [r["member"] for r in shown] == names and seconds > 0
    need = max(Estimated.substeps_for(analysis.model_arm(2, e), loop.reference, 0.01)
               for e in ({}, {"young": 0.2}, {"young": -0.2}))
    for r in rows:
        assert set(r) == {"member", "errors", "status", "final_error", "settling_time",
                          "peak_error", "peak_torque", "failure_time", "substeps", "floor"}
        assert r["substeps"] == need and r["floor"] == 1e-3 and r["status"] == 0
        assert r["peak_error"] >= r["final_error"] > 0
    assert rows[1]["errors"] == {"young": 0.2}
    # a stiffer model is a different controller: a different run
    assert rows[1]["final_error"] != rows[2]["final_error"]


@pytest.mark.slow
def test_raw_box_rows_are_the_raw_regulators_runs():
    """noise_delay_box(estimated=False): each member's row is the raw regulator's run on
    that member's model with the loop's noise and delay; no substeps, no prediction."""
    from soro_spt import measures

    loop = _loop()
    box = dict(density=0.1)
    rows, _ = analysis.noise_delay_box(loop, box, ("singles",), estimated=False)
    assert [r["member"] for r in rows] == ["density +10%", "density -10%"]
    for r, (_, errors) in zip(rows, analysis.box_members(box, ("singles",))):
        model = analysis.model_arm(2, errors)
        sol = loop.simulate(loop.regulator(model), model, noise=loop.noise(), delay=loop.delay)
        assert r["substeps"] is None and r["status"] == int(sol.status) == 0
        err = np.asarray(measures.strain_error(sol, loop.reference))
        assert r["final_error"] == pytest.approx(float(err[-1]), rel=1e-9)
    with pytest.raises(ValueError, match="predict is the estimated loop's floor"):
        analysis.noise_delay_box(loop, box, ("singles",), estimated=False, predict=True)
