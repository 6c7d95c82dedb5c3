# Transient I: omega shutdown (q = 0.1 1/s), prevailing elastic force (c = -1 1/s^2): x oscillates and decays.
# Paper sample data: m = 1 kg, k1 = 10 N/m, L = 1 m, H = 3 m, omega0 = 3 rad/s, J_z = 1 kg m^2.
# x0 = 0 m, v0 = 1 m/s: the paper gives no initial state for I-V (ERRATA #16, #21).
# Usable as a --params-file of the sim node and by blade_osc.load_scenario('transient_i').
/**:
  ros__parameters:
    k2: 10.0
    brake_torque: 0.3
    damping: 1.0  # N s/m: A = 1 1/s; the paper's four A values are not given (README)
    duration: 10.0  # s: the paper's span; the simulator pauses there
