scenario: ../scenarios/paper/scenario1-nominal.yaml
controllers: [aismc, "aismc:robust", pid, smc, smc_bl, stsmc, px4, "px4:scaled"]
n: 10000
seed: 2026
set:
  link.both.loss.kind: bernoulli
  faults: [{type: loss_of_effectiveness, rotor: 1, t_s: 10.0, loss: 0.0}]
  criteria.max_rms_error_rad: {roll: 0.05, pitch: 0.05}
vary:
  link.both.latency_s: {uniform: [0.02, 0.08]}
  link.both.loss.rate: {uniform: [0.05, 0.20]}
  uncertainty.inertia_scale: {uniform: [0.7, 1.3]}
  uncertainty.thrust_coeff_scale: {uniform: [0.8, 1.2]}
  uncertainty.drag_coeff_scale: {uniform: [0.8, 1.2]}
  disturbance.all_axes.constant_nm: {normal: [0.0, 0.03]}
  disturbance.all_axes.sine_amplitude_nm: {uniform: [0.0, 0.01]}
  disturbance.all_axes.sine_frequency_rad_s: {loguniform: [0.5, 10.0]}
  faults[0].rotor: {choice: [1, 2, 3, 4]}
  faults[0].t_s: {uniform: [1.0, 29.0]}
  faults[0].loss: {uniform: [0.0, 0.3]}
