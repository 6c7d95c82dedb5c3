"""Rig parameters: one frozen, validated dataclass in SI units (REP-103).

The field names are the public contract: the simulator node declares a ROS
parameter of the same name for each, with the unit, description and range
given in FIELDS, so the ROS descriptors and this validation never disagree.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass


@dataclass(frozen=True)
class FieldSpec:
    unit: str
    description: str
    low: float
    high: float


# Inclusive ranges, so a ROS FloatingPointRange can state them exactly.
# Strictly positive quantities get a small positive floor instead of an
# open interval for the same reason.
FIELDS: dict[str, FieldSpec] = {
    'mass': FieldSpec('kg', 'mass m of the bead', 1e-6, 1e6),
    'k1': FieldSpec('N/m', 'stiffness k1 of the vertical hub spring', 1e-6, 1e9),
    'k2': FieldSpec('N/m', 'stiffness k2 of the spring holding the bead to the hub', 0.0, 1e9),
    'damping': FieldSpec('N*s/m', 'viscous damper coefficient; the paper\'s A is damping/mass',
                         0.0, 1e9),
    'half_length': FieldSpec('m', 'half length L of the rod; the end stops sit at x = +-L',
                             1e-3, 1e3),
    'shaft_height': FieldSpec('m', 'height H of the hub above the base', 0.0, 1e3),
    'omega0': FieldSpec('rad/s', 'initial angular speed of the shaft', 0.0, 1e4),
    'shaft_inertia': FieldSpec('kg*m^2', 'axial moment of inertia J_z of the shaft', 1e-9, 1e9),
    'brake_torque': FieldSpec('N*m', 'brake torque M_f; positive brakes (never reverses the '
                              'shaft), negative drives', -1e6, 1e6),
    'axial_force': FieldSpec('N', 'constant force along the rod (the paper\'s mu*m)', -1e6, 1e6),
    'gravity': FieldSpec('m/s^2', 'gravitational acceleration', 0.0, 100.0),
    'x0': FieldSpec('m', 'initial bead position along the rod (|x0| < half_length)', -1e3, 1e3),
    'v0': FieldSpec('m/s', 'initial bead velocity along the rod', -1e4, 1e4),
    'z0': FieldSpec('m', 'initial vertical hub displacement', -1e3, 1e3),
    'zdot0': FieldSpec('m/s', 'initial vertical hub velocity', -1e4, 1e4),
}


@dataclass(frozen=True)
class RigParams:
    """Physical parameters and initial state of the rig.

    Defaults are the paper's sample data for transient I, with the forced
    case's initial conditions x0 = 0, v0 = 1 (the paper gives none for I-V).
    """

    mass: float = 1.0
    k1: float = 10.0
    k2: float = 10.0
    damping: float = 1.0
    half_length: float = 1.0
    shaft_height: float = 3.0
    omega0: float = 3.0
    shaft_inertia: float = 1.0
    brake_torque: float = 0.3
    axial_force: float = 0.0
    gravity: float = 9.81
    x0: float = 0.0
    v0: float = 1.0
    z0: float = 0.0
    zdot0: float = 0.0

    def __post_init__(self):
        for name in FIELDS:
            problem = field_problem(name, getattr(self, name))
            if problem:
                raise ValueError(problem)
            # Store plain floats: an int or numpy scalar would leak into messages.
            object.__setattr__(self, name, float(getattr(self, name)))
        if abs(self.x0) >= self.half_length:
            raise ValueError(
                f'x0 = {self.x0} m: must satisfy |x0| < half_length = {self.half_length} m '
                '(the bead starts between the end stops)')

    # Derived quantities, named as in the paper.
    @property
    def damping_rate(self) -> float:
        """The paper's A = damping/mass, 1/s (ERRATA #4)."""
        return self.damping / self.mass

    @property
    def angular_accel(self) -> float:
        """Shaft angular acceleration -M_f/J_z, rad/s^2, before any stop at omega = 0."""
        return -self.brake_torque / self.shaft_inertia

    @property
    def q(self) -> float:
        """The paper's q = M_f / (J_z omega0), 1/s (omega = omega0 (1 - q t))."""
        if self.omega0 == 0.0:
            raise ValueError('q = M_f/(J_z omega0) is undefined for omega0 = 0')
        return self.brake_torque / (self.shaft_inertia * self.omega0)

    @property
    def axial_accel(self) -> float:
        """The paper's mu = axial_force/mass, m/s^2."""
        return self.axial_force / self.mass

    def replace(self, **changes) -> 'RigParams':
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def field_problem(name: str, value) -> str | None:
    """Why `value` is not acceptable for field `name`, or None if it is."""
    spec = FIELDS.get(name)
    if spec is None:
        return f'{name}: unknown rig parameter (known: {", ".join(FIELDS)})'
    # bool is an int to Python, and a string is no number: refuse both
    # rather than read True as 1 kg.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return f'{name} = {value!r}: must be a real number in {spec.unit}'
    try:
        value = float(value)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value) or not spec.low <= value <= spec.high:
        return (f'{name} = {value} {spec.unit}: must be a finite number in '
                f'[{spec.low:g}, {spec.high:g}] {spec.unit}')
    return None
