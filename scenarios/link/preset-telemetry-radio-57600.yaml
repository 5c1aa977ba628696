# The telemetry-radio-57600 preset (SiK radio): 57600 baud serial queueing, TDM jitter, 1 % bursty loss.
name: link-preset-telemetry-radio-57600
description: "The telemetry-radio-57600 preset (SiK radio): 57600 baud serial queueing, TDM jitter, 1 % bursty loss"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 30.0
physics_dt_s: 0.01
control_rate_hz: 100.0
seed: 1
clock: lockstep
divergence_limit_rad: 1.4

# The reference of scenarios/paper/scenario1-nominal.yaml (nominal plant, no disturbance, no fault).
# The paper does not state its references. All three paper scenarios use this same one (ours):
# smooth steps (a^3/(s+a)^3, a = 2 rad/s) whose amplitudes are increments, so the levels are
# roll 0 -> +0.1 (2 s) -> -0.1 (12 s) -> 0 (22 s); pitch 0 -> -0.1 (4 s) -> +0.1 (14 s) -> 0 (24 s);
# yaw 0 -> 0.5 (6 s) -> 0.2 (16 s) -> 0 (26 s).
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

controller: {name: aismc, preset: robust}

link:
  preset: telemetry-radio-57600

# "Held attitude while following the commanded steps", the same bounds for every controller (not fitted
# to any run; scenarios/README.md says where each number comes from). The default verdict applies on top.
# - after the first second, roll and pitch within half the smallest commanded step (0.05 rad) at every
#   instant, yaw within half its smallest step (0.1 rad): the vehicle visibly follows its command;
# - in the last 3 s, roll and pitch within 1 deg (0.0175 rad) at every instant: it sits where commanded.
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
