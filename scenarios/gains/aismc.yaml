# AISMC gains. Triples are [roll, pitch, yaw]; 5-lists are Theta_hat_0..4 (the same on every axis).
# The law and every departure from the paper's printed text: docs/aismc-derivation.md.
presets:
  # The corrected law of the paper with pure sign switching and nothing added (Section IV values).
  paper:
    lambda1: [5.0, 5.0, 5.0]          # 1/s
    lambda2: [1.0, 1.0, 1.0]          # 1/s^2
    c: [100.0, 100.0, 100.0]          # 1/s
    K: [1.0, 1.0, 1.0]
    theta_init: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]   # the paper's Theta = 0.0001
    gamma: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]        # not in the paper: ours (sensitivity in the docs)
    switching: sign
    boundary_layer: [1.0, 1.0, 1.0]   # unused with sign switching
    adaptation_dead_zone: [0.0, 0.0, 0.0]
    theta_min: null
    theta_max: null
    leakage: 0.0
    accel_estimate: model             # angular acceleration from the nominal model and the applied torque
    accel_filter_hz: 20.0             # unused with the model estimate
    law: corrected
    max_dt_s: 0.1
    adaptation_time_s: 0.5            # unused: no field is 'auto'
  # The corrected law with its bounds, boundary layer, dead zone and adaptation gains derived from the
  # vehicle (torque authority of the rotors, inertia) and the sensor (noise std as it reaches sigma) at
  # build time: 'auto' fields, computed by controller/aismc_derive.py (the derivation is its docstring and
  # docs/aismc-derivation.md, "Robust preset: bounds derived from the vehicle"). Numbers given instead
  # (a scenario's controller.gains, or --set controller.gains.X=...) win; summary.json records what
  # was derived. The surface (lambda1, lambda2, c) and K are the paper's.
  robust:
    lambda1: [5.0, 5.0, 5.0]
    lambda2: [1.0, 1.0, 1.0]
    c: [100.0, 100.0, 100.0]
    K: [1.0, 1.0, 1.0]
    theta_init: auto                  # Theta_0 = nominal J of the axis; Theta_1..4 = 1e-4 (the paper's)
    gamma: auto                       # each bound reaches its maximum in adaptation_time_s at |sigma| = eps
    switching: sat
    boundary_layer: auto              # eps: the sampled fast loop keeps half its stability margin at G_max
    adaptation_dead_zone: auto        # 16 std of the sensor noise as it reaches sigma
    theta_min: auto                   # [J/2, 0, 0, 0, 0]
    theta_max: auto                   # [2 J, tau/(2T), tau/(2T), tau/2, tau/2]: tau the axis torque authority
    leakage: auto                     # 1/s on Theta_hat_1..4: under the torque the largest holdable rotor
                                      # loss needs, Theta3 and Theta4 settle on their bound tau/2 (0.7 1/s)
    accel_estimate: model
    accel_filter_hz: 20.0
    law: corrected
    max_dt_s: 0.1
    adaptation_time_s: 0.5            # s, T of the derivation
  # Eqs. (5), (15), (17) exactly as printed. Diverges within seconds: kept to show it, never to fly.
  printed:
    lambda1: [5.0, 5.0, 5.0]
    lambda2: [1.0, 1.0, 1.0]
    c: [100.0, 100.0, 100.0]
    K: [1.0, 1.0, 1.0]
    theta_init: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]
    gamma: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]
    switching: sign
    boundary_layer: [1.0, 1.0, 1.0]
    adaptation_dead_zone: [0.0, 0.0, 0.0]
    theta_min: null
    theta_max: null
    leakage: 0.0
    accel_estimate: model
    accel_filter_hz: 20.0
    law: printed
    max_dt_s: 0.1
    adaptation_time_s: 0.5            # unused: no field is 'auto'
