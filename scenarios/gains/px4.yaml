# PX4-style cascade (controller/px4.py): angle P -> body-rate PID with feed-forward. Triples are
# [roll, pitch, yaw]. Every value is the PX4 default of the parameter named beside it (mc_att_control and
# mc_rate_control params, PX4-Autopilot v1.14; newer releases ship MC_ROLL_P = MC_PITCH_P = 4.0), in
# PX4's units. Not tuned to this vehicle or to any scenario.
#
# Scaling to the paper's vehicle: PX4's rate loop outputs a normalised torque in [-1, 1], and PX4's
# control allocation (pseudo-inverse of the effectiveness, normalised: a unit roll/pitch command moves
# each rotor by 1/sqrt(2) of its thrust range, a unit yaw command by the whole range) makes one unit
# 6.28 N m on roll and pitch and 1.07 N m on yaw with the rotors of Table I (controller/authority.py,
# px4_unit_torque). So MC_ROLLRATE_P = 0.15 is 0.94 N m per rad/s here and MC_YAWRATE_P = 0.2 is
# 0.21 N m per rad/s. With the paper's large inertia this gives: roll rate-loop pole 0.94 / 0.1065 =
# 8.8 rad/s, angle loop omega_n = 7.6 rad/s, damping 0.58; yaw 0.21 / 0.14 = 1.5 rad/s, omega_n =
# 2.1 rad/s, damping 0.37, behind the 2 Hz MC_YAW_TQ_CUTOFF: what PX4's defaults do on this airframe
# before anyone tuned it (a yaw loop that lags a 0.5 rad step by ~0.1 rad).
presets:
  paper:
    angle_p: [6.5, 6.5, 2.8]               # MC_ROLL_P, MC_PITCH_P, MC_YAW_P (1/s)
    rate_max_deg_s: [220.0, 220.0, 200.0]  # MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    rate_p: [0.15, 0.15, 0.2]              # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    rate_i: [0.2, 0.2, 0.1]                # MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I
    rate_d: [0.003, 0.003, 0.0]            # MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D
    rate_ff: [0.0, 0.0, 0.0]               # MC_ROLLRATE_FF, MC_PITCHRATE_FF, MC_YAWRATE_FF
    rate_k: [1.0, 1.0, 1.0]                # MC_ROLLRATE_K, MC_PITCHRATE_K, MC_YAWRATE_K
    int_lim: [0.3, 0.3, 0.3]               # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
    integrator_attenuation_deg_s: 400.0    # RateControl::updateIntegral's i_factor constant
    dgyro_cutoff_hz: 30.0                  # IMU_DGYRO_CUTOFF (the D term's rate derivative)
    yaw_torque_cutoff_hz: 2.0              # MC_YAW_TQ_CUTOFF
    max_dt_s: 0.1                          # ours: longer sample gaps are integrated as 0.1 s
    reference_airframe: none               # the rate gains are normalised to this vehicle's unit as given
  # The same PX4 defaults, carried over from the airframe they are set for (the x500 of PX4's Gazebo SITL)
  # by keeping their closed-loop rate dynamics: at build time the rate P, I, D and FF are multiplied per
  # axis by (unit_x500 / J_x500) / (unit / J) (controller/px4_scaling.py, whose docstring has the
  # derivation and the x500's constants with their sources), so rate_p * unit / J is what it is on the
  # x500: roll/pitch rate pole 38 rad/s, yaw 3.6 rad/s. With Table I's vehicle the factors are 4.30, 4.47,
  # 2.34 (MC_ROLLRATE_P 0.15 -> 0.646, MC_YAWRATE_P 0.2 -> 0.468); summary.json records them
  # (controller_derived). Angle P, rate limits, integrator and output limits (fractions of the normalised
  # range) and the filters are PX4's, unchanged. Numbers here are PX4's x500 values: a --set on rate_p is
  # scaled too. Not tuned to this vehicle or to any scenario.
  scaled:
    angle_p: [6.5, 6.5, 2.8]
    rate_max_deg_s: [220.0, 220.0, 200.0]
    rate_p: [0.15, 0.15, 0.2]
    rate_i: [0.2, 0.2, 0.1]
    rate_d: [0.003, 0.003, 0.0]
    rate_ff: [0.0, 0.0, 0.0]
    rate_k: [1.0, 1.0, 1.0]
    int_lim: [0.3, 0.3, 0.3]
    integrator_attenuation_deg_s: 400.0
    dgyro_cutoff_hz: 30.0
    yaw_torque_cutoff_hz: 2.0
    max_dt_s: 0.1
    reference_airframe: x500               # PX4's SITL x500 (controller/px4_scaling.py, X500)
