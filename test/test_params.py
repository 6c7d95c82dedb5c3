"""RigParams: the paper's sample data as defaults, and validation of every field."""
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from blade_osc.params import ALL_FIELDS, EXTENSION_FIELDS, FIELDS, field_problem, RigParams

# The paper's fields; test_richer_model.py checks EXTENSION_FIELDS the same way.
NAMES = sorted(FIELDS)

# Bounds whose neighbourhood needs a companion change to be valid on its own
# (|x0| < half_length <= 1e3 m).
COMPANION = {'x0': {'half_length': 1e3}}


def test_fields_are_the_dataclass_fields():
    assert set(ALL_FIELDS) == {f.name for f in dataclasses.fields(RigParams)}
    assert not set(FIELDS) & set(EXTENSION_FIELDS)
    for name, spec in ALL_FIELDS.items():
        assert spec.low <= spec.high and spec.unit and spec.description, name
        default = getattr(RigParams(), name)
        assert spec.low <= default <= spec.high, name


def test_defaults_are_the_paper_sample_data():
    p = RigParams()
    # m = 1 kg, k1 = 10 N/m, k2 = 10 N/m, A = 1 1/s, L = 1 m, H = 3 m, omega0 = 3 rad/s,
    # J_z = 1 kg m^2, q = 0.1 1/s (M_f = 0.3 N m), no axial force, g = 9.81,
    # x0 = 0, v0 = 1 (the forced case's initial state), z0 = zdot0 = 0.
    expected = dict(mass=1.0, k1=10.0, k2=10.0, damping=1.0, half_length=1.0,
                    shaft_height=3.0, omega0=3.0, shaft_inertia=1.0, brake_torque=0.3,
                    axial_force=0.0, gravity=9.81, x0=0.0, v0=1.0, z0=0.0, zdot0=0.0,
                    # the richer model, off
                    friction_static=0.0, friction_kinetic=0.0, incline=0.0, couple_shaft=False)
    assert dataclasses.asdict(p) == expected
    assert p.extensions_on == ()
    assert p.q == pytest.approx(0.1, rel=1e-15)
    assert p.damping_rate == 1.0
    assert p.angular_accel == pytest.approx(-0.3)
    assert p.axial_accel == 0.0
    # c = omega0^2 - k2/m = -1 1/s^2 for transient I (ERRATA #7)
    assert p.omega0 ** 2 - p.k2 / p.mass == -1.0


def _just_outside(spec):
    return [math.nextafter(spec.low, -math.inf), math.nextafter(spec.high, math.inf),
            spec.low - 1.0, spec.high * 2.0 + 1.0]


@pytest.mark.parametrize('name', NAMES)
def test_every_field_rejects_non_finite_and_out_of_range(name):
    spec = FIELDS[name]
    for value in [math.nan, math.inf, -math.inf] + _just_outside(spec):
        with pytest.raises(ValueError, match=rf'^{name} = ') as info:
            RigParams(**{name: value, **COMPANION.get(name, {})})
        assert spec.unit in str(info.value)
        assert field_problem(name, value) is not None


@pytest.mark.parametrize('name', NAMES)
def test_every_field_accepts_its_range(name):
    spec = FIELDS[name]
    inside = [spec.low, spec.high, 0.5 * (spec.low + spec.high)]
    if name == 'x0':  # |x0| < half_length = 1e3 at most
        inside = [math.nextafter(-1e3, 0.0), math.nextafter(1e3, 0.0), 0.0]
    for value in inside:
        p = RigParams(**{name: value, **COMPANION.get(name, {})})
        assert getattr(p, name) == value
        assert field_problem(name, value) is None


def test_the_ranges_say_what_the_quantities_are():
    """The tests above take their bounds from FIELDS, so a widened range would pass them:
    here the physics the ranges must keep. Strictly positive: a mass, a hub stiffness, a
    rod, an inertia (0 would divide); never negative: stiffness k2, damping, H, gravity,
    the shaft's initial speed (the brake law's sense is that of omega0 >= 0), friction;
    the rod's tilt short of vertical."""
    for name in ('mass', 'k1', 'half_length', 'shaft_inertia'):
        assert FIELDS[name].low > 0.0, name
        with pytest.raises(ValueError):
            RigParams(**{name: 0.0})
    for name in ('k2', 'damping', 'shaft_height', 'gravity', 'omega0', 'friction_static',
                 'friction_kinetic'):
        assert ALL_FIELDS[name].low == 0.0, name
        with pytest.raises(ValueError):
            RigParams(**{name: -1e-9})
    low, high = EXTENSION_FIELDS['incline'].low, EXTENSION_FIELDS['incline'].high
    assert -math.pi / 2 <= low < 0.0 < high <= math.pi / 2


def test_values_are_stored_as_plain_floats():
    p = RigParams(mass=2, k1=np.float64(3.0), k2=np.int64(4))
    for name in ('mass', 'k1', 'k2'):
        assert type(getattr(p, name)) is float
    assert (p.mass, p.k1, p.k2) == (2.0, 3.0, 4.0)


@pytest.mark.parametrize('value', [None, 'heavy', 1 + 2j, [1.0]])
def test_non_numbers_refused(value):
    with pytest.raises(ValueError, match=r'^mass = '):
        RigParams(mass=value)


def test_bool_refused():
    with pytest.raises(ValueError, match=r'^mass = '):
        RigParams(mass=True)


def test_huge_int_refused_with_value_error():
    with pytest.raises(ValueError, match=r'^mass = '):
        RigParams(mass=10 ** 400)


def test_unknown_field_problem():
    assert 'unknown' in field_problem('spin', 1.0)


@pytest.mark.parametrize('x0', [1.0, -1.0, 1.5, -7.0])
def test_bead_must_start_between_the_stops(x0):
    with pytest.raises(ValueError, match='x0'):
        RigParams(x0=x0, half_length=1.0)


def test_bead_just_inside_the_stops():
    for x0 in (math.nextafter(1.0, 0.0), math.nextafter(-1.0, 0.0)):
        assert RigParams(x0=x0).x0 == x0
    assert RigParams(x0=2.5, half_length=3.0).x0 == 2.5


def test_derived_quantities():
    p = RigParams(mass=2.0, damping=1.0, brake_torque=0.6, shaft_inertia=2.0, omega0=3.0,
                  axial_force=-3.0)
    assert p.damping_rate == 0.5
    assert p.q == pytest.approx(0.1, rel=1e-15)
    assert p.angular_accel == -0.3
    assert p.axial_accel == -1.5
    assert RigParams(brake_torque=-0.3).q == pytest.approx(-0.1, rel=1e-15)
    with pytest.raises(ValueError, match='omega0'):
        RigParams(omega0=0.0).q


def test_frozen_and_replace_validates():
    p = RigParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass = 2.0
    q = p.replace(mass=2.0)
    assert q.mass == 2.0 and p.mass == 1.0
    with pytest.raises(ValueError, match=r'^mass = '):
        p.replace(mass=math.nan)
    with pytest.raises(ValueError, match='x0'):
        p.replace(half_length=0.5, x0=0.6)


def _values(spec):
    span = max(spec.high - spec.low, 1.0)
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
        st.floats(spec.low - span, spec.high + span),
        st.floats(spec.low, spec.high),
        st.sampled_from([spec.low, spec.high, math.nextafter(spec.low, -math.inf),
                         math.nextafter(spec.high, math.inf), 0.0, -0.0])
    )


@settings(max_examples=300, deadline=None)
@given(data=st.data(), name=st.sampled_from(NAMES))
def test_accept_iff_in_range(data, name):
    spec = FIELDS[name]
    value = data.draw(_values(spec), label=name)
    changes = {name: value, **COMPANION.get(name, {})}
    ok = math.isfinite(value) and spec.low <= value <= spec.high
    if name == 'x0':
        ok = ok and abs(value) < 1e3
    if name == 'half_length':
        ok = ok and value > 0.0  # x0 = 0 default
    if ok:
        assert getattr(RigParams(**changes), name) == value
    else:
        with pytest.raises(ValueError, match=rf'^{name} = |x0'):
            RigParams(**changes)


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries({name: st.floats(FIELDS[name].low, FIELDS[name].high)
                              for name in NAMES}))
def test_in_range_combinations(values):
    if abs(values['x0']) < values['half_length']:
        p = RigParams(**values)
        assert {k: v for k, v in dataclasses.asdict(p).items() if k in FIELDS} == values
    else:
        with pytest.raises(ValueError, match='x0'):
            RigParams(**values)
