"""Rigs with the paper's motion but other masses and inertias, for the physics tests.

Every scenario has m = 1 kg and J_z = 1 kg m^2, where a missing division by m or J_z
(or a missing factor m in R_y, R_z) changes nothing.
"""


def heavier(p, mass_factor=2.5, inertia_factor=2.0):
    """The same motion with a bead `mass_factor` times heavier on a shaft
    `inertia_factor` times the inertia: k1, k2, damping and the axial force
    scaled with m, the brake torque with J_z. k2/m goes from 10 to 25 1/s^2
    in the formulas that forget the mass, the angular acceleration doubles in
    those that forget J_z, and R_y, R_z grow 2.5x."""
    return p.replace(mass=p.mass * mass_factor, k1=p.k1 * mass_factor, k2=p.k2 * mass_factor,
                     damping=p.damping * mass_factor, axial_force=p.axial_force * mass_factor,
                     shaft_inertia=p.shaft_inertia * inertia_factor,
                     brake_torque=p.brake_torque * inertia_factor)
