# A long run with noisy measurements: hover at zero attitude with a few small smooth steps on top.
# Meant for checking that adaptation stays bounded under noise over minutes (AISMC preset robust).
name: noisy-hover-300s
description: "300 s near hover, angle noise 0.002 rad and rate noise 0.01 rad/s (1 sigma), AISMC robust"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 300.0
physics_dt_s: 0.01
control_rate_hz: 100.0
seed: 7
clock: lockstep
divergence_limit_rad: 1.4

# Zero reference plus a few small smooth steps (amplitudes are increments; every axis ends at 0).
reference:
  roll:
    - {type: constant, value_rad: 0.0}
    - {type: smooth_step, t_s: 60.0, amplitude_rad: 0.1}
    - {type: smooth_step, t_s: 120.0, amplitude_rad: -0.1}
  pitch:
    - {type: constant, value_rad: 0.0}
    - {type: smooth_step, t_s: 90.0, amplitude_rad: -0.1}
    - {type: smooth_step, t_s: 150.0, amplitude_rad: 0.1}
  yaw:
    - {type: constant, value_rad: 0.0}
    - {type: smooth_step, t_s: 180.0, amplitude_rad: 0.3}
    - {type: smooth_step, t_s: 240.0, amplitude_rad: -0.3}

# White Gaussian noise, 1 sigma, on each measured Euler angle and body rate; no bias.
sensor_noise: {angle_std_rad: 0.002, rate_std_rad_s: 0.01}

controller: {name: aismc, preset: robust}

# "Held attitude for five minutes under noise" (scenarios/README.md): after the first second roll and pitch
# within half the commanded 0.1 rad steps (0.05 rad), yaw within half its 0.3 rad steps (0.15 rad); the
# rotors at a limit in at most 5 % of the steps; chattering at most what a linear attitude loop of 10 rad/s
# bandwidth passes from this noise to its command, J sqrt((w sigma_rate)^2 + (w^2 sigma_angle)^2) =
# 0.0238 / 0.0247 / 0.0313 N m; for AISMC, the switching gains each below half the axis's torque authority
# at hover thrust (2.68 N m roll/pitch, 0.323 N m yaw), all the way to 300 s.
criteria:
  must_not_diverge: true
  checks:
    - name: follows-steps
      type: tracking
      window: {start: start, skip_s: 1.0}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.15}
    - name: saturation
      type: saturation
      window: {start: start, skip_s: 1.0}
      max_fraction: {roll: 0.05, pitch: 0.05, yaw: 0.05}
    - name: chattering
      type: chattering
      window: {start: start, skip_s: 1.0}
      max_rms_hf_nm: {roll: 0.0238, pitch: 0.0247, yaw: 0.0313}
    - name: switching-gains
      type: estimates
      controller: aismc
      ranges:
        theta3_roll: [0.0, 1.34]
        theta4_roll: [0.0, 1.34]
        theta3_pitch: [0.0, 1.34]
        theta4_pitch: [0.0, 1.34]
        theta3_yaw: [0.0, 0.161]
        theta4_yaw: [0.0, 0.161]
