# The rig's default configuration: the paper's sample data for transient I
# (m = 1 kg, k1 = k2 = 10 N/m, A = 1 1/s, L = 1 m, H = 3 m, omega0 = 3 rad/s,
# J_z = 1 kg m^2, M_f = 0.3 N m so q = 0.1 1/s) with x0 = 0 m, v0 = 1 m/s.
# Both nodes read their declared defaults from this file, so it is the one
# place defaults are set; pass a copy with --params-file to change them. One
# "/**" section: each node takes its own keys and the shared rig ones, and a
# key no node of the package knows is refused as a typo. (A node-specific
# section would also work, but rcl lets it beat a later -p on the command line.)
# SI units throughout.
/**:
  ros__parameters:
    # Rig (blade_osc.RigParams): read by the simulator and by the monitor's forecast.
    mass: 1.0
    k1: 10.0
    k2: 10.0
    damping: 1.0
    half_length: 1.0
    shaft_height: 3.0
    omega0: 3.0
    shaft_inertia: 1.0
    brake_torque: 0.3
    axial_force: 0.0
    gravity: 9.81
    x0: 0.0
    v0: 1.0
    z0: 0.0
    zdot0: 0.0
    # Richer model (blade_osc.params.EXTENSION_FIELDS, README "Richer model (off by default)"):
    # all off here, so the runs are the paper's. The three numbers apply at the next step,
    # couple_shaft at the next ~/reset.
    friction_static: 0.0  # Coulomb mu_s (dimensionless): stuck while |other axial force| <= mu_s*N
    friction_kinetic: 0.0  # Coulomb mu_k <= mu_s (dimensionless): mu_k*N against the sliding
    incline: 0.0  # rad; > 0 lifts the +x end of the rod: gravity adds -g*sin(incline) along it
    couple_shaft: false  # true: a torque-commanded shaft turns under the bead's reaction
    # Commands: the simulator refuses larger ones and the monitor's forecast ignores them; the
    # monitor's interlock brakes with max_brake_torque.
    max_brake_torque: 10.0
    max_omega: 100.0
    max_angular_accel: 1.0
    command_timeout: 0.0  # s of sim time: the sim brakes with max_brake_torque after it; 0: off
    # Simulator (blade_sim)
    integration_rate: 1000
    publish_rate: 100  # Hz of sim time; the monitor reads it too, to count missed samples
    real_time_factor: 1.0
    publish_clock: true
    start_paused: false
    max_catch_up: 0.1
    max_wakeup_rate: 1000.0  # Hz of wall time; past it each wake-up publishes several samples
    realtime_priority: 0  # 1-99: SCHED_FIFO for the sim process (needs CAP_SYS_NICE); 0: default
    marker_rate: 20.0  # Hz of wall time: rig_markers for RViz/Foxglove; 0: off
    diagnostics_rate: 1.0  # Hz of wall time, besides a publication on each change of level
    marker_force_scale: 0.05  # m/N: length of the reaction arrow
    end_stop: halt
    restitution: 0.5
    duration: 0.0
    interlock_topic: blade_monitor/interlock  # the monitor's ~/interlock, obeyed; "": none
    # s of wall-clock time: the monitor offers this liveliness lease on ~/interlock and
    # asserts it at 10 Hz; the sim latches its interlock when it lapses; 0: no watchdog
    interlock_lease: 1.0
    # Fault injection (what is published only; the integrator's truth is untouched)
    fault_freeze: false
    fault_drop_fraction: 0.0
    fault_noise_std: 0.0
    fault_seed: 0
    # Monitor (blade_monitor)
    warn_fraction: 0.9
    ry_limit: 10.0
    stale_timeout: 0.5
    interlock: brake
    forecast_horizon: 2.0
    rig_interlock_topic: blade_sim/interlocked  # the sim's ~/interlocked: a latch left is taken over
