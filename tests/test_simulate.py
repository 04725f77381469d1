"""Multi-rate simulator: exact discrete closed loop, loop counts, compile-once, failures,
vmap over controllers, the paper's experiment 1 and the PD baseline.

(Reverse-mode gradients of the cost through the simulator against central differences:
tests/test_closed_loop_sweeps.py.)"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as S
from soro_spt import measures
from soro_spt.control import (
    FastBackstepping,
    PDController,
    SetPoint,
    SlowBackstepping,
    SPTController,
)
from soro_spt.partition import Partition, split
from soro_spt.simulate import (
    MAX_STEPS,
    NONFINITE,
    SUCCESS,
    SimulationError,
    raise_if_failed,
    simulate_pd,
    simulate_spt,
)

ARM = S.paper_arm(3, quadrature_points=2)  # structure tests: cheap to compile
PART = Partition(3, fast=(0, 1), slow=(2,))
REF = SetPoint.uniform(3, [0.1, -0.2, 0.0, 1.05, 0.3, 0.0])
H, M_EVERY, T1 = 0.02, 5, 1.0  # 50 fast periods, 10 slow periods


def _ctrl(kp=5.0, kd=0.5):
    return SPTController(PART, FastBackstepping(jnp.asarray(kp), jnp.asarray(kd)),
                         SlowBackstepping(kr=1.0, kp=0.5), lam=0.5)


@pytest.fixture(scope="module")
def runs():
    """Both plants, targets held, on the small arm (each compiled once for the module)."""
    kw = dict(t1=T1, h_fast=H, slow_every=M_EVERY)
    return {p: simulate_spt(ARM, _ctrl(), REF, plant=p, **kw) for p in ("full", "decomposed")}


def _discrete_design(sol, ctrl):
    """The sampled-data design in closed form: a double integrator per strain, whose
    acceleration is the fast law (re-sampled every h_f, ``eps`` of the sample) and the
    slow law (re-sampled every h_s), held in between."""
    q_d = np.asarray(REF.q)
    e, v = np.asarray(sol.q[0]) - q_d, np.asarray(sol.qd[0])
    kp_f, kd_f = float(ctrl.fast.kp), float(ctrl.fast.kd)
    kr, kp_s, tau = float(ctrl.slow.kr), float(ctrl.slow.kp), float(ctrl.slow.tau)
    fi, si = PART.fast_index, PART.slow_index
    es, vs = [e.copy()], [v.copy()]
    a = np.zeros_like(e)
    for i in range(len(sol.ts) - 1):
        if i % M_EVERY == 0:
            a[si] = -2 / tau * v[si] - (1 + kp_s / kr) * e[si] / tau**2
        eps = float(sol.records["eps"][i])
        a[fi] = -2 / eps * v[fi] - (1 + kp_f / kd_f) * e[fi] / eps**2
        e, v = e + H * v + 0.5 * H**2 * a, v + H * a
        es.append(e.copy())
        vs.append(v.copy())
    return np.array(es) + q_d, np.array(vs)


@pytest.mark.parametrize("plant", ["full", "decomposed"])
@pytest.mark.slow
def test_targets_held_follow_the_discrete_design_exactly(runs, plant):
    """On the full PCS plant (and on the decomposed scheme) the held-target loop is the
    two-rate sampled double integrator of the design: any error in the block algebra,
    the coupling terms, the inversion or the hold schedule shows up here."""
    sol = runs[plant]
    assert int(sol.status) == SUCCESS
    q, qd = _discrete_design(sol, _ctrl())
    if plant == "decomposed":
        # The slow state is frozen during the inner loop and jumps at the slow boundary.
        q_s, qd_s = split(PART, sol.q)[1], split(PART, sol.qd)[1]
        np.testing.assert_array_equal(q_s[1:M_EVERY], np.repeat(q_s[:1], M_EVERY - 1, 0))
        keep = np.arange(0, 51, M_EVERY)
        np.testing.assert_allclose(q_s[keep], split(PART, q)[1][keep], rtol=0, atol=1e-9)
        np.testing.assert_allclose(qd_s[keep], split(PART, qd)[1][keep], rtol=0, atol=1e-8)
        sol, q, qd = split(PART, sol.q)[0], split(PART, q)[0], split(PART, qd)[0]
        sol = type("Fast", (), {"q": sol, "qd": split(PART, runs[plant].qd)[0]})
    np.testing.assert_allclose(sol.q, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sol.qd, qd, rtol=0, atol=1e-8)
    sol = runs[plant]
    # Constant acceleration inside a period: Dopri5 takes one step per period.
    assert sol.num_steps.tolist() == [1] * 50
    if plant == "decomposed":
        assert sol.num_slow_steps.shape == (10,)


@pytest.mark.slow
def test_decomposed_tracks_full_and_records(runs):
    full, dec = runs["full"], runs["decomposed"]
    # At the slow boundaries they differ only through eps sampled at the frozen slow
    # state: small, not zero.
    keep = np.arange(0, 51, M_EVERY)
    dev = float(jnp.max(jnp.abs(full.q[keep] - dec.q[keep])))
    assert 0 < dev < 1e-2
    n = 50
    assert full.ts.shape == (n + 1,) and full.q.shape == (n + 1, 18) and full.u.shape == (n, 18)
    np.testing.assert_allclose(full.ts[1:] - full.ts[:-1], H, rtol=1e-12)
    assert full.records["V2"].shape == full.records["V3"].shape == full.Sigma.shape == full.records["eps"].shape == (n,)
    np.testing.assert_array_equal(full.sample_times, full.ts[:-1])
    np.testing.assert_allclose(full.Sigma, 0.5 * full.records["V2"] + 0.5 * full.records["V3"], rtol=1e-12)
    assert float(full.Sigma[-1]) < 0.2 * float(full.Sigma[0])
    assert full.stats["num_steps"] == n and full.stats["num_periods"] == n


@pytest.mark.slow
def test_compiles_once_and_the_slow_torque_is_held_for_m_fast_periods():
    """Torque hold, decomposed plant: ``u_s`` changes exactly every ``h_s / h_f`` periods,
    the slow solves count ``t1 / h_s``, and new gains do not retrace."""
    m, h, t1 = 3, 0.01, 0.06

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def run(ctrl):
        return simulate_spt(ARM, ctrl, REF, t1=t1, h_fast=h, slow_every=m, hold="torque",
                            plant="decomposed", throw=False)

    a = run(_ctrl(5.0, 0.5))
    b = run(_ctrl(7.0, 0.9))  # same shapes, new values: no second trace
    for sol in (a, b):
        assert int(sol.status) == SUCCESS
        assert sol.num_steps.shape == (6,) and sol.num_slow_steps.shape == (2,)
        u_s = np.asarray(split(PART, sol.u)[1]).reshape(2, m, 6)
        np.testing.assert_array_equal(u_s, np.repeat(u_s[:, :1], m, 1))  # held
        assert np.abs(u_s[1, 0] - u_s[0, 0]).max() > 1e-6  # and re-sampled
        u_f = np.asarray(split(PART, sol.u)[0])
        assert np.all(np.abs(np.diff(u_f, axis=0)).max(1) > 0)  # fast: every period
    assert not np.allclose(a.q, b.q)


@pytest.mark.slow
def test_failures_are_reported_with_time_and_state(runs):
    """A non-finite initial state: status NONFINITE at t = 0 (throw=False), a clear
    ``SimulationError`` naming the time and the state (throw=True)."""
    bad = S.rest_strain(ARM).at[4].set(jnp.nan)
    kw = dict(t1=T1, h_fast=H, slow_every=M_EVERY)
    sol = simulate_spt(ARM, _ctrl(), REF, q0=bad, throw=False, **kw)
    assert int(sol.status) == NONFINITE and float(sol.failure_time) == 0.0
    assert np.isnan(sol.failure_q[4])
    assert int(jnp.sum(sol.num_steps)) == 0  # frozen from the failure on
    with pytest.raises(SimulationError, match=r"non-finite in the period starting at t = 0 s"):
        simulate_spt(ARM, _ctrl(), REF, q0=bad, **kw)


@pytest.mark.slow
def test_exhausted_step_budget_is_reported():
    arm = S.paper_arm(2, quadrature_points=1)
    part, ref = Partition.proximal(2, 1), SetPoint.uniform(2, [0, 0, 0, 1, 0.3, 0])
    ctrl = SPTController(part, FastBackstepping(jnp.asarray(5.0), jnp.asarray(0.5)))
    kw = dict(t1=0.02, h_fast=0.01, slow_every=2, hold="torque", max_steps=1)
    sol = simulate_spt(arm, ctrl, ref, throw=False, **kw)
    assert int(sol.status) == MAX_STEPS and float(sol.failure_time) == 0.0
    assert bool(sol.result == S.Status.max_steps) and not bool(sol.result == S.Status.success)
    assert S.Status[sol.result] == S.STATUS_MESSAGES[MAX_STEPS]
    with pytest.raises(SimulationError, match=r"step budget .*max_steps = 1 per period"):
        simulate_spt(arm, ctrl, ref, **kw)
    # throw=True under a transformation: a runtime error with the status's message.
    with pytest.raises(Exception, match=r"step budget \(max_steps per period\) was exhausted"):
        jax.block_until_ready(eqx.filter_jit(lambda c: simulate_spt(arm, c, ref, **kw).q)(ctrl))


@pytest.mark.slow
def test_model_argument_is_the_controllers_arm():
    """``model=`` equal to the plant reproduces the exact-model run; a wrong stiffness in
    the model changes the closed loop (the inversion uses the model, the plant the arm).

    Without ``model=`` the solver's first stage of each period reuses the sample's terms
    (the plant's own at the period's start); with it the solver evaluates that stage
    itself: the two paths give the same run, step for step."""
    arm = S.paper_arm(2, quadrature_points=1)
    part, ref = Partition.proximal(2, 1), SetPoint.uniform(2, [0, 0, 0, 1, 0.3, 0])
    ctrl = SPTController(part, FastBackstepping(jnp.asarray(5.0), jnp.asarray(0.5)))
    kw = dict(t1=0.5, h_fast=0.05, slow_every=2)
    exact = simulate_spt(arm, ctrl, ref, **kw)
    same = simulate_spt(arm, ctrl, ref, model=S.paper_arm(2, quadrature_points=1), **kw)
    wrong = simulate_spt(arm, ctrl, ref, model=S.paper_arm(2, quadrature_points=1,
                                                           young=1.001 * 110e3), **kw)
    np.testing.assert_allclose(same.q, exact.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(same.qd, exact.qd, rtol=0, atol=1e-11)
    np.testing.assert_allclose(same.u, exact.u, rtol=1e-12, atol=1e-10)
    np.testing.assert_array_equal(same.num_steps, exact.num_steps)
    # 0.1 % of stiffness error already moves the strains by more than 1e-3
    # (docs/controllers.md, "Robustness to model error").
    assert int(wrong.status) == SUCCESS
    assert float(jnp.max(jnp.abs(wrong.q - exact.q))) > 1e-3


@pytest.mark.slow
def test_vmap_over_controllers_isolates_a_diverging_member(runs):
    """A batch of controllers (gain leaves batched): the unstable member fails alone."""
    ctrls = eqx.filter_vmap(_ctrl)(jnp.array([5.0, 1e9]), jnp.array([0.5, 0.5]))
    sols = eqx.filter_vmap(lambda c: simulate_spt(ARM, c, REF, t1=T1, h_fast=H,
                                                  slow_every=M_EVERY, throw=False))(ctrls)
    assert sols.status.tolist()[0] == SUCCESS and sols.status.tolist()[1] != SUCCESS
    np.testing.assert_allclose(sols.q[0], runs["full"].q, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(sols.q[1]))  # frozen at the last finite state
    with pytest.raises(SimulationError, match=r"batch members \[1\] failed"):
        raise_if_failed(sols, "batch")


@pytest.mark.slow
def test_experiment_1_full_plant_settles():
    """The paper's experiment 1 (its quick configuration, as ``experiments.two_axis --quick``
    runs it: 6 pieces, 4 fast / 2 slow, Kp = 5, Kd = 0.5, h_f = 0.02 s, h_s = 0.1 s, 10 s)
    on the full plant: inside the 2 % band, final error below 1e-3."""
    from soro_spt.analysis import run_row

    t1 = 10.0
    arm = S.paper_arm(6)
    ref = SetPoint.uniform(6, [0.0, 0.0, 0.0, 1.0, 0.5, 0.0])
    ctrl = S.SPTController(Partition.proximal(6, 4), S.FastBackstepping(5.0, 0.5),
                           S.SlowBackstepping(tau=1.0))
    sol = S.simulate(arm, ctrl, ref, t1=t1, h_fast=0.02, slow_every=5, throw=False,
                     rtol=1e-6, atol=1e-8, max_steps=4096)
    record = run_row(sol, ref)
    assert int(sol.status) == SUCCESS
    ts = float(measures.settling_time(sol, ref))
    assert np.isfinite(ts) and ts < t1 and record["settling_time"] == ts
    assert float(measures.final_error(sol, ref)) < 1e-3
    # Slow pieces: the critically damped design, e(t) ~ (1 + t) e^{-t} e(0), to O(h).
    e_s = np.asarray(split(ctrl.partition, sol.q - ref.q)[1])[:, 4]
    t = np.asarray(sol.ts)
    np.testing.assert_allclose(e_s, -0.5 * (1 + t) * np.exp(-t), atol=0.02)


@pytest.mark.slow
def test_pd_converges_and_its_lyapunov_function_decreases():
    """PD (paper gains) on the full plant: ``V`` never increases along the run and drops
    100-fold in 3 s; the target is an exponentially stable equilibrium (its slowest mode,
    a lightly damped bending oscillation, is what makes PD take minutes, see
    docs/controllers.md)."""
    arm = S.paper_arm(3, quadrature_points=2)
    ref = SetPoint.uniform(3, [0.0, 0.0, 0.0, 1.0, 0.5, 0.0])
    pd = PDController(5.0, 0.5)
    sol = simulate_pd(arm, pd, ref, t1=3.0, dt=0.05)
    assert int(sol.status) == SUCCESS
    V = np.asarray(sol.Sigma)
    assert np.all(np.diff(V) <= 1e-9 * V[0])  # dV/dt = -qd^T (Y + Kd + D) qd <= 0
    assert V[-1] < 1e-2 * V[0]
    err = np.asarray(measures.strain_error(sol, ref))
    assert err[-1] < err[0]

    def closed_loop(y):
        q, qd = y[:18], y[18:]
        u = pd.control(arm, q, qd, ref(0.0))
        return jnp.concatenate([qd, S.forward_dynamics(arm, q, qd, u)])

    f = jax.jit(closed_loop)
    y_d = np.concatenate([np.asarray(ref.q), np.zeros(18)])
    np.testing.assert_allclose(f(y_d), 0.0, atol=1e-9)
    d = 1e-6  # central-difference Jacobian: one compiled function, 72 calls
    jac = np.stack([(np.asarray(f(y_d + d * e)) - np.asarray(f(y_d - d * e))) / (2 * d)
                    for e in np.eye(36)], 1)
    assert np.linalg.eigvals(jac).real.max() < -1e-3


def test_bad_inputs():
    ctrl = _ctrl()
    kw = dict(t1=1.0, h_fast=0.01)
    with pytest.raises(ValueError, match=r"h_slow = 0.025 must be a positive integer multiple "
                                         r"of h_fast = 0.01"):
        simulate_spt(ARM, ctrl, REF, h_slow=0.025, **kw)
    with pytest.raises(ValueError, match="slow_every must be a positive integer"):
        simulate_spt(ARM, ctrl, REF, slow_every=2.5, **kw)
    with pytest.raises(ValueError, match="contradicts h_slow / h_fast = 5"):
        simulate_spt(ARM, ctrl, REF, slow_every=3, h_slow=0.05, **kw)
    with pytest.raises(ValueError, match=r"t1 = 1.05 must be a positive integer multiple of "
                                         r"h_slow = 0.1"):
        simulate_spt(ARM, ctrl, REF, t1=1.05, h_fast=0.01)
    with pytest.raises(ValueError, match=r"each of shape \(18,\) for a 3-piece arm"):
        simulate_spt(ARM, ctrl, SetPoint.uniform(4, [0, 0, 0, 1, 0, 0]), **kw)
    with pytest.raises(ValueError, match="Partition has 3 pieces but the arm has 4"):
        simulate_spt(S.paper_arm(4), ctrl, SetPoint.uniform(4, [0, 0, 0, 1, 0, 0]), **kw)
    with pytest.raises(ValueError, match="plant must be 'full' or 'decomposed'"):
        simulate_spt(ARM, ctrl, REF, plant="exact", **kw)
    with pytest.raises(ValueError, match="hold must be 'acceleration' or 'torque'"):
        simulate_spt(ARM, ctrl, REF, hold="none", **kw)
    with pytest.raises(ValueError, match="differentiation must be 'reverse'.*got 'backward'"):
        simulate_spt(ARM, ctrl, REF, differentiation="backward", **kw)
    with pytest.raises(ValueError, match="h_fast must be a positive finite number"):
        simulate_spt(ARM, ctrl, REF, t1=1.0, h_fast=-0.01)
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        simulate_spt(ARM, ctrl, REF, max_steps=0, **kw)
    with pytest.raises(ValueError, match=r"q0 must have shape \(18,\)"):
        simulate_spt(ARM, ctrl, REF, q0=jnp.zeros(12), **kw)
    with pytest.raises(ValueError, match="plant='decomposed' needs a controller with a fast/slow"):
        simulate_spt(ARM, PDController(1.0, 1.0), REF, plant="decomposed", **kw)
    with pytest.raises(TypeError, match="controller must be a soro_spt.control.Controller"):
        simulate_spt(ARM, object(), REF, **kw)
    with pytest.raises(ValueError, match=r"PDController.kp must be a scalar, \(18,\)"):
        simulate_pd(ARM, PDController(jnp.ones(6), 1.0), REF, t1=1.0)
    with pytest.raises(ValueError, match=r"t1 = 1 must be a positive integer multiple of h_slow = 0.3"):
        simulate_pd(ARM, PDController(1.0, 1.0), REF, t1=1.0, dt=0.3)
    with pytest.raises(ValueError, match="model must be an Arm with the plant's 3 pieces"):
        simulate_spt(ARM, ctrl, REF, model=S.paper_arm(2), **kw)
