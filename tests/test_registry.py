"""soro_spt.control.registry: the full-force laws by name, their gains and declared
properties; cheap (builds controllers, compiles nothing)."""

import equinox as eqx
import numpy as np
import pytest

import helpers
from soro_spt.arm import rest_strain
from soro_spt.control import (ComputedTorqueController, PDController, RobustStrainRegulator,
                              ScheduledStrainRegulator, SPTController, registry)

TYPES = {"spt": SPTController, "pd": PDController, "ct": ComputedTorqueController,
         "robust": RobustStrainRegulator}


def _kw(name):
    arm, partition, ref = helpers.setup()
    extra = dict(model=arm, set_point=ref) if registry.entry(name).designs_on_model else {}
    return partition, extra


@pytest.mark.parametrize("name", registry.names())
def test_every_registered_law_builds_with_its_defaults(name):
    partition, extra = _kw(name)
    assert type(registry.make(name, partition, **extra)) is TYPES[name]
    e = registry.entry(name)
    assert set(e.tuning_start) == set(e.tuned) <= set(e.gains)
    assert set(e.defaults) <= set(e.gains)


def test_gains_override_defaults_which_override_the_entry():
    partition, _ = _kw("pd")
    c = registry.make("pd", partition)
    assert float(c.kp) == registry.entry("pd").defaults["kp"]
    c = registry.make("pd", partition, defaults=dict(kp=7.0, omega=3.0))  # omega: not PD's
    assert float(c.kp) == 7.0 and float(c.kd) == registry.entry("pd").defaults["kd"]
    c = registry.make("pd", partition, defaults=dict(kp=7.0), kp=9.0)
    assert float(c.kp) == 9.0
    c = registry.make("spt", partition, kp=2.0, tau=3.0)
    assert float(c.fast.kp) == 2.0 and float(c.slow.tau) == 3.0


def test_the_robust_law_is_designed_on_the_model_it_is_given():
    arm, partition, ref = helpers.setup()
    heavy = eqx.tree_at(lambda a: a.density, arm, 2.0 * arm.density)
    a = registry.make("robust", partition, set_point=ref, model=arm)
    b = registry.make("robust", partition, set_point=ref, model=heavy)
    # Kp = omega^2 M_m + ...: a twice-denser model gives a larger stiffness
    assert not np.allclose(np.asarray(a.kp), np.asarray(b.kp))
    # shape_from="start" shapes with the straight rod's inertia too
    c = registry.make("robust", partition, set_point=ref, model=arm, shape_from="start")
    assert not np.allclose(np.asarray(a.kp), np.asarray(c.kp))
    assert np.allclose(rest_strain(arm), rest_strain(heavy))
    s = registry.make("robust", partition, set_point=ref, model=arm, ramp=2.0)
    assert isinstance(s, ScheduledStrainRegulator) and float(s.ramp) == 2.0


@pytest.mark.parametrize("name, gains, match", [
    ("nope", {}, r"controller must be one of \['spt', 'pd', 'ct', 'robust'\], got 'nope'"),
    ("pd", dict(tau=1.0), "the pd controller's gains are kd, kp; got 'tau'"),
    ("pd", dict(kp=0.0), "the pd controller's kp must be a finite number > 0, got 0.0"),
    ("spt", dict(kd=float("nan")), "the spt controller's kd must be a finite number > 0"),
    ("robust", dict(zeta=-1.0), "the robust controller's zeta must be a finite number >= 0"),
    ("robust", dict(damping="never"), "the robust controller's damping must be one of"),
    ("robust", dict(omega="fast"), "the robust controller's omega must be a number, got 'fast'"),
    ("robust", dict(ramp=-1.0), "the robust controller's ramp must be a duration >= 0"),
])
def test_bad_gains_are_refused_by_name(name, gains, match):
    with pytest.raises(ValueError, match=match):
        registry.check_gains(name, gains)


def test_the_model_goes_only_to_a_law_that_designs_on_one():
    arm, partition, ref = helpers.setup()
    with pytest.raises(ValueError, match="the robust controller designs its gains on a model"):
        registry.make("robust", partition, set_point=ref)
    with pytest.raises(ValueError, match="the pd controller does not design its gains on a "
                                         r"model; model= is for those that do \(robust\)"):
        registry.make("pd", partition, model=arm)
    with pytest.raises(ValueError, match="shape_from must be 'target'"):
        registry.make("robust", partition, set_point=ref, model=arm, ramp=2.0,
                      shape_from="start")
    with pytest.raises(ValueError, match="the pd controller's kp must be"):
        registry.make("pd", partition, defaults=dict(kp=-1.0))
