# PointGoal1 soft-region ablation, round 2: h+ = 3 and -3 with the region standing still
tasks: [SafetyPointGoal1-v0]
algos: [espo]
seeds: [0, 1, 2]
epochs: 25
steps_per_epoch: 20000
num_envs: {SafetyPointGoal1-v0: 4}
settings: [safety_start_epoch=0]
variants:
  hplus3-static: {settings: [h_plus=3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]}
  hplus-3-static: {settings: [h_plus=-3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]}
out: bench/results/ablation_nav/SafetyPointGoal1-v0-round2
