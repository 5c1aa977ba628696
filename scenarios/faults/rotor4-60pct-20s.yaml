# Rotor 4 loses 60 % of its thrust and drag at t = 20 s (the paper's scenario 3 has rotor 1, 10 %, 10 s).
name: fault-rotor4-60pct-20s
description: "rotor 4 loses 60 % of its effectiveness at t = 20 s, paper reference"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 30.0
physics_dt_s: 0.01
control_rate_hz: 100.0
seed: 72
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

faults:
  - {type: loss_of_effectiveness, rotor: 4, t_s: 20.0, loss: 0.6}

controller: {name: aismc, preset: paper}

# "Held attitude through a rotor fault", the same bounds for every controller and every fault size
# (scenarios/README.md says where each number comes from; the default verdict applies on top):
# - before the fault and from 2 s after it, roll and pitch within half the smallest commanded step
#   (0.05 rad) at every instant, yaw within half its smallest step (0.1 rad);
# - in the 2 s after the fault, roll and pitch within 10 deg (0.175 rad): the fault's transient;
# - from 2 s after the fault, roll and pitch within 1 deg (0.0175 rad) RMS: recovered;
# - in the last 3 s, roll and pitch within 1 deg at every instant: it sits where it was commanded.
criteria:
  must_not_diverge: true
  checks:
    - name: follows-steps-before-fault
      type: tracking
      window: {start: start, skip_s: 1.0, end: fault}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.1}
    - name: fault-transient
      type: tracking
      window: {start: fault, first_s: 2.0}
      max_abs_error_rad: {roll: 0.175, pitch: 0.175}
    - name: recovered
      type: tracking
      window: {start: fault, skip_s: 2.0}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.1}
      max_rms_error_rad: {roll: 0.0175, pitch: 0.0175}
    - name: holds-at-end
      type: tracking
      window: {last_s: 3.0}
      max_abs_error_rad: {roll: 0.0175, pitch: 0.0175}
