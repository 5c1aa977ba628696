# Fault forms: rotor 3 loses 50 % of its thrust (not its drag) gradually over 2 s from t = 5 s and recovers at
# t = 15 s; rotor 1 loses 50 % of its drag torque (not its thrust) at t = 20 s. The thrust loss tilts; the drag
# loss only acts on yaw.
name: fault-forms-ramp-clear-drag
description: "rotor 3 thrust -50 % ramped 5-7 s, cleared at 15 s; rotor 1 drag -50 % at 20 s"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 30.0
physics_dt_s: 0.01
control_rate_hz: 100.0
seed: 43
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
  - {type: loss_of_effectiveness, rotor: 3, t_s: 5.0, thrust_loss: 0.5, ramp_s: 2.0, end_s: 15.0}
  - {type: loss_of_effectiveness, rotor: 1, t_s: 20.0, drag_loss: 0.5}

controller: {name: aismc, preset: paper}

# "Held attitude through each change": the bounds of scenarios/faults/*.yaml, with a 2 s transient allowed
# after each sudden change (the clearing at 15 s, the drag loss at 20 s); the ramp (5-7 s) is gradual and is
# tracked through (scenarios/README.md).
criteria:
  must_not_diverge: true
  checks:
    - name: follows-steps-through-ramp
      type: tracking
      window: {start: start, skip_s: 1.0, end: "faults[0].end"}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.1}
    - name: after-clearing
      type: tracking
      window: {start: "faults[0].end", skip_s: 2.0, end: "faults[1]"}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.1}
    - name: after-drag-loss
      type: tracking
      window: {start: "faults[1]", skip_s: 2.0}
      max_abs_error_rad: {roll: 0.05, pitch: 0.05, yaw: 0.1}
    - name: transients
      type: tracking
      window: {start: start, skip_s: 1.0}
      max_abs_error_rad: {roll: 0.175, pitch: 0.175}
    - name: holds-at-end
      type: tracking
      window: {last_s: 3.0}
      max_abs_error_rad: {roll: 0.0175, pitch: 0.0175}
