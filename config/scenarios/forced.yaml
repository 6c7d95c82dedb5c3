# The paper's forced case: A = 1 1/s, a = 9/100, b = -9/5, c = -1 1/s^2, mu = 1 m/s^2,
# x(0) = 0, xdot(0) = 1. With m = 1 kg, omega0 = 3 rad/s, J_z = 1 kg m^2 that is
# k2 = 10 N/m, brake_torque = 0.3 N m (q = 0.1 1/s), damping = 1 N s/m, axial_force = 1 N.
# Usable as a --params-file of the sim node and by blade_osc.load_scenario('forced').
/**:
  ros__parameters:
    k2: 10.0
    brake_torque: 0.3
    damping: 1.0
    axial_force: 1.0
    x0: 0.0
    v0: 1.0
    duration: 10.0  # s: the paper's span; the simulator pauses there
