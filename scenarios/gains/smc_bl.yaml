# Boundary-layer SMC (controller/smc_bl.py), u = J (x_d'' + C e_dot) - f + K sat(s / phi).
# Triples are [roll, pitch, yaw]. Derived from the vehicle, not tuned to a scenario
# (tests/test_smc_bl.py recomputes every number from scenarios/vehicles/paper-quad.yaml):
#   D   disturbance bound, N m = the torque request that holds the largest single-rotor loss the vehicle
#       can hold (69.8 %; controller/authority.py loss_torque: 0.983 roll/pitch, 0.118 yaw) + the paper's
#       scenario-2 disturbance bound 0.065 N m = 1.048, 1.048, 0.183;
#   K   = min(D + eta J, tau), eta = 1 rad/s^2 of reaching acceleration, tau the torque authority
#       (2.68 / 2.68 / 0.323 N m; yaw is capped by it);
#   phi = 2 K dt / J at dt = 0.01 s: the sampled s inside the layer has its pole at 0.5;
#   C   the surface slope, a design choice (not derived): 4 1/s on roll and pitch, 2 1/s on yaw (an error
#       time constant of 0.25 s / 0.5 s, like PX4's angle loop).
# Steady error inside the layer |e| <= phi D / (K C): 0.049 rad roll, 0.047 pitch, 0.013 yaw.
presets:
  paper:
    C: [4.0, 4.0, 2.0]           # 1/s
    K: [1.154, 1.158, 0.3228]    # N m
    phi: [0.2167, 0.2096, 0.04611]  # rad/s
