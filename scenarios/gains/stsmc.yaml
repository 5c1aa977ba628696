# Super-twisting SMC (controller/stsmc.py), u = J (x_d'' + C e_dot + k1 |s|^(1/2) sign(s) + z) - f,
# z_dot = k2 sign(s). Triples are [roll, pitch, yaw]. Derived, not tuned to a scenario
# (tests/test_stsmc.py recomputes every number from scenarios/vehicles/paper-quad.yaml):
#   L   bound on the derivative of the lumped disturbance per unit inertia, rad/s^3: the disturbance bound
#       D of smc_bl.yaml (1.048 / 1.048 / 0.183 N m: the largest holdable single-rotor loss plus the
#       paper's scenario-2 disturbance) arriving over 0.5 s, L = D / (J 0.5 s) = 19.7, 19.0, 2.62;
#   G   input-gain range from +-30 % inertia error (the paper's uncertainty): G_m = 0.7, G_M = 1.3;
#   k2  = 2 L / G_m;  k1 = sqrt(4 L G_M (k2 + L) / (G_m^3 (k2 - L))), Levant's (1993) sufficient
#       condition with equality;
#   C   the surface slope, a design choice as in smc_bl.yaml.
# A fault that starts as a step has no bounded derivative: the condition then holds from just after it.
presets:
  paper:
    C: [4.0, 4.0, 2.0]           # 1/s
    k1: [24.89, 24.43, 9.081]    # rad^(1/2) / s^(3/2)
    k2: [56.21, 54.17, 7.483]    # rad/s^3
    max_dt_s: 0.1                # longer sample gaps are integrated as 0.1 s
