"""Rig parameters: one frozen, validated dataclass in SI units (REP-103).

The field names are the public contract: the simulator node declares a ROS
parameter of the same name for each, with the unit, description and range
given in FIELDS, so the ROS descriptors and this validation never disagree.

EXTENSION_FIELDS are the richer model's switches (dry friction, an inclined
rod, a shaft coupled to the bead; richer_model.py), all off by default so the
paper's cases stay exact. They are a table of their own so that the paper's
fields can be told from them (the closed form takes only those); ALL_FIELDS is
both tables, what RigParams holds and what the nodes declare.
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
    kind: type = float  # float, or bool for a switch (low and high are then False, True)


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

# The richer model (richer_model.py). Each is off at its default; then the
# integrator runs the paper's model on its own code path, bit for bit.
EXTENSION_FIELDS: dict[str, FieldSpec] = {
    'friction_static': FieldSpec('dimensionless', 'Coulomb static friction coefficient mu_s: '
                                 'the bead sticks while the other axial forces stay within '
                                 'mu_s*N, N = |(R_y, R_z)| (0: off)', 0.0, 10.0),
    'friction_kinetic': FieldSpec('dimensionless', 'Coulomb kinetic friction coefficient mu_k '
                                  '<= mu_s: a sliding bead feels mu_k*N against its velocity '
                                  '(0: off)', 0.0, 10.0),
    'incline': FieldSpec('rad', "tilt of the rod: positive lifts the +x end, so the hub's "
                         "effective gravity g + z'' adds -(g + z'')*sin(incline) along the rod "
                         "and the rod carries R_z*cos(incline) normal to it (0: level, the "
                         "paper's rod)", -math.pi / 2, math.pi / 2),
    'couple_shaft': FieldSpec('bool', 'torque-commanded shaft free under the bead\'s reaction: '
                              '(J_z + m x^2) omega\' = tau - 2 m x xdot omega, omega a state '
                              '(false: omega prescribed, the paper\'s model)', False, True, bool),
}
ALL_FIELDS: dict[str, FieldSpec] = {**FIELDS, **EXTENSION_FIELDS}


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
    # The richer model, off (EXTENSION_FIELDS).
    friction_static: float = 0.0
    friction_kinetic: float = 0.0
    incline: float = 0.0
    couple_shaft: bool = False

    def __post_init__(self):
        for name, spec in ALL_FIELDS.items():
            problem = field_problem(name, getattr(self, name))
            if problem:
                raise ValueError(problem)
            # Store plain floats: an int or numpy scalar would leak into messages.
            object.__setattr__(self, name, spec.kind(getattr(self, name)))
        if abs(self.x0) >= self.half_length:
            raise ValueError(
                f'x0 = {self.x0} m: must satisfy |x0| < half_length = {self.half_length} m '
                '(the bead starts between the end stops)')
        if self.friction_kinetic > self.friction_static:
            raise ValueError(
                f'friction_kinetic = {self.friction_kinetic}: must not exceed friction_static '
                f'= {self.friction_static} (a bead that slides from rest feels less friction '
                'than held it)')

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

    @property
    def extensions_on(self) -> tuple[str, ...]:
        """Names of the richer model's switches that are not at their off value."""
        return tuple(name for name in EXTENSION_FIELDS
                     if getattr(self, name) != getattr(RigParams, name))

    def require_paper_model(self, what: str) -> None:
        """ValueError naming `what` unless every extension is off."""
        if self.extensions_on:
            raise ValueError(f'{what} is the paper\'s model only: '
                             f'{", ".join(self.extensions_on)} must be off (0 / false)')

    def replace(self, **changes) -> 'RigParams':
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def field_problem(name: str, value) -> str | None:
    """Why `value` is not acceptable for field `name`, or None if it is."""
    spec = ALL_FIELDS.get(name)
    if spec is None:
        return f'{name}: unknown rig parameter (known: {", ".join(ALL_FIELDS)})'
    if spec.kind is bool:  # a switch: refuse 0/1 and strings rather than guess
        return None if isinstance(value, bool) else f'{name} = {value!r}: must be a bool'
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


def starting_law_problem(params: RigParams, max_brake_torque: float,
                         max_omega: float) -> str | None:
    """Why the rig's starting law asks for more than a command may, or None.
    The brake_torque parameter is the rig's first command, at start and at
    every reset, and omega0 its speed then: beyond max_brake_torque or
    max_omega, the limits would bind the commands only."""
    # ros2 param set/load send one parameter at a time: say how to change both.
    if abs(params.brake_torque) > max_brake_torque:
        return (f'brake_torque = {params.brake_torque:g} N*m: the starting command must '
                f'satisfy |brake_torque| <= max_brake_torque = {max_brake_torque:g} N*m (to '
                'change both one at a time, raise max_brake_torque before brake_torque, or lower '
                'brake_torque before max_brake_torque; or set both in one atomic call)')
    if params.omega0 > max_omega:
        return (f'omega0 = {params.omega0:g} rad/s: the starting speed must satisfy '
                f'omega0 <= max_omega = {max_omega:g} rad/s (to change both one at a time, raise '
                'max_omega before omega0, or lower omega0 before max_omega; or set both in one '
                'atomic call)')
    return None
