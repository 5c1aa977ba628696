# The paper reference on the nominal plant with measurement noise: 0.002 rad on each measured angle and
# 0.01 rad/s on each body rate (1 sigma, white; a good MEMS attitude estimate), as in examples/noisy-hover-300s.
name: noise-paper-reference
description: "paper reference, nominal plant, angle noise 0.002 rad, rate noise 0.01 rad/s"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 30.0
physics_dt_s: 0.01
control_rate_hz: 100.0
seed: 45
clock: lockstep
divergence_limit_rad: 1.4

# The reference of the paper scenarios (scenarios/paper/*.yaml): smooth steps (a^3/(s+a)^3, a = 2 rad/s)
# whose amplitudes are increments: roll 0 -> +0.1 (2 s) -> -0.1 (12 s) -> 0 (22 s); pitch 0 -> -0.1 (4 s)
# -> +0.1 (14 s) -> 0 (24 s); yaw 0 -> 0.5 (6 s) -> 0.2 (16 s) -> 0 (26 s).
reference:
  roll:
    - {type: smooth_step, t_s: 2.0, amplitude_rad: 0.1, bandwidth_rad_s: 2.0}
    - {type: smooth_step, t_s: 12.0, amplitude_rad: -0.2, bandwidth_rad_s: 2.0}
    - {type: smooth_step, t_s: 22.0, amplitude_rad: 0.1, bandwidth_rad_s: 2.0}
  pitch:
    - {type: smooth_step, t_s: 4.0, amplitude_rad: -0.1, bandwidth_rad_s: 2.0}
    - {type: smooth_step, t_s: 14.0, amplitude_rad: 0.2, bandwidth_rad_s: 2.0}
    - {type: smooth_step, t_s: 24.0, amplitude_rad: -0.1, bandwidth_rad_s: 2.0}
  yaw:
    - {type: smooth_step, t_s: 6.0, amplitude_rad: 0.5, bandwidth_rad_s: 2.0}
    - {type: smooth_step, t_s: 16.0, amplitude_rad: -0.3, bandwidth_rad_s: 2.0}
    - {type: smooth_step, t_s: 26.0, amplitude_rad: -0.2, bandwidth_rad_s: 2.0}

sensor_noise: {angle_std_rad: 0.002, rate_std_rad_s: 0.01}

controller: {name: aismc, preset: paper}

# "Held attitude while following the commanded steps", the same bounds for every controller (not fitted
# to any run; scenarios/README.md says where each number comes from). The default verdict applies on top.
# - after the first second, roll and pitch within half the smallest commanded step (0.05 rad) at every
#   instant, yaw within half its smallest step (0.1 rad): the vehicle visibly follows its command;
# - in the last 3 s, roll and pitch within 1 deg (0.0175 rad) at every instant: it sits where commanded.
# Plus: saturation, chattering and the AISMC switching gains (below).
criteria:
  must_not_diverge: true
  checks:
    - name: follows-steps
      type: tracking
      window: {start: start, skip_s: 1.0}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.1}
    - name: holds-at-end
      type: tracking
      window: {last_s: 3.0}
      max_abs_error_rad: {roll: 0.0175, pitch: 0.0175}
    # Rotors at a limit in at most 5 % of the control steps on each axis: beyond brief transients the
    # controller asks for more than the vehicle has, and the mixer's clipping, not the law, flies it.
    - name: saturation
      type: saturation
      window: {start: start, skip_s: 1.0}
      max_fraction: {roll: 0.05, pitch: 0.05, yaw: 0.05}
    # Chattering: with noisy measurements every controller passes some noise to its command. The bound is
    # what a linear attitude loop of 10 rad/s bandwidth (above PX4's default angle gain, 6.5 1/s) passes:
    # J sqrt((w sigma_rate)^2 + (w^2 sigma_angle)^2), w = 10 rad/s, sigma 0.01 rad/s and 0.002 rad:
    # 0.0238 / 0.0247 / 0.0313 N m RMS above ~10 Hz on roll / pitch / yaw.
    - name: chattering
      type: chattering
      window: {start: start, skip_s: 1.0}
      max_rms_hf_nm: {roll: 0.0238, pitch: 0.0247, yaw: 0.0313}
    # AISMC only: the switching gains Theta_hat_3, Theta_hat_4 (N m each, the steady torque of the switching
    # term) each stay below half the axis's torque authority at hover thrust, so that together they never
    # ask for more than the rotors have: 1.34 N m on roll and pitch, 0.161 N m on yaw.
    - name: switching-gains
      type: estimates
      controller: aismc
      window: {start: start}
      ranges:
        theta3_roll: [0.0, 1.34]
        theta4_roll: [0.0, 1.34]
        theta3_pitch: [0.0, 1.34]
        theta4_pitch: [0.0, 1.34]
        theta3_yaw: [0.0, 0.161]
        theta4_yaw: [0.0, 0.161]
