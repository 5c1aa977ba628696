# Paper, Section IV, scenario 2: time-varying disturbance with non-zero mean plus 30 % model uncertainty.
name: paper-2-disturbance-uncertainty
description: "Section IV scenario 2: 0.06 + 0.005 sin(4 t) N m on every axis, plant J 30 % larger, b and d 30 % smaller"
vehicle: ../vehicles/paper-quad.yaml
duration_s: 30.0
physics_dt_s: 0.01            # the paper's fixed RK4 step
control_rate_hz: 100.0
seed: 2
clock: lockstep
divergence_limit_rad: 1.4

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

# "sinusoidal moments of the form 0.005 sin(4t) + 0.06 [N m] applied to the body frame": the same
# torque on each of the three body axes, from t = 0.
disturbance:
  all_axes: {constant_nm: 0.06, sine_amplitude_nm: 0.005, sine_frequency_rad_s: 4.0, sine_phase_rad: 0.0}

# "30 % model uncertainty in the inertia, thrust coefficient, and drag coefficient": the paper gives no
# direction. Scaling all three by the same factor changes nothing the attitude sees (b l / J, d / J and the
# gyroscopic terms are ratios), so each is taken 30 % off toward the harder side: the true inertia 30 %
# larger and the rotors 30 % weaker than the controller's model. Control effectiveness b l / J and d / J
# are then 0.7 / 1.3 = 0.54 of nominal on every axis (docs/reproduction.md, "How scenario 2 reads the
# paper's uncertainty"; scenarios/uncertainty/effectiveness-high.yaml has the other corner).
uncertainty: {inertia_scale: 1.3, thrust_coeff_scale: 0.7, drag_coeff_scale: 0.7}

controller: {name: aismc, preset: paper}

# "Held attitude while following the commanded steps", the same bounds for every controller (not fitted
# to any run; scenarios/README.md says where each number comes from). The default verdict applies on top.
# - after the first second, roll and pitch within half the smallest commanded step (0.05 rad) at every
#   instant, yaw within half its smallest step (0.1 rad): the vehicle visibly follows its command;
# - in the last 3 s, roll and pitch within 1 deg (0.0175 rad) at every instant: it sits where commanded;
# - the rotors rarely at a limit and no chattering (below).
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
    # The paper's "no chattering": above ~10 Hz at most 1 % of the axis's torque authority at hover thrust
    # (roll/pitch b l / sqrt(2) * m g / b = 2.68 N m, yaw d * m g / b = 0.323 N m): 0.027 and 0.0032 N m RMS.
    - name: chattering
      type: chattering
      window: {start: start, skip_s: 1.0}
      max_rms_hf_nm: {roll: 0.027, pitch: 0.027, yaw: 0.0032}
