# 5 s smoke scenario: one small smooth step per axis on the nominal plant. Runs in well under a second.
name: quick
description: "5 s smoke test: one small smooth step per axis, nominal plant"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 5.0
physics_dt_s: 0.01
control_rate_hz: 100.0
seed: 0

reference:
  roll:  [{type: smooth_step, t_s: 0.5, amplitude_rad: 0.1}]
  pitch: [{type: smooth_step, t_s: 1.0, amplitude_rad: -0.1}]
  yaw:   [{type: smooth_step, t_s: 1.5, amplitude_rad: 0.2}]

controller: {name: aismc, preset: paper}

# A smoke test: the default verdict (held attitude), and the vehicle answers every command: the error never
# reaches the size of the commanded step (a controller that did not move would sit at it).
criteria:
  must_not_diverge: true
  checks:
    - name: answers-commands
      type: tracking
      max_abs_error_rad: {roll: 0.1, pitch: 0.1, yaw: 0.2}
