# CarGoal1 soft-region ablation, round 2: h+ in {0, -3} moving, h+ = 3 standing still
tasks: [SafetyCarGoal1-v0]
algos: [espo]
seeds: [0, 1, 2]
epochs: 25
steps_per_epoch: 20000
num_envs: {SafetyCarGoal1-v0: 4}
settings: [safety_start_epoch=0]
variants:
  hplus0-moving: {settings: [h_plus=0, h_minus=-6, decay_h_plus=true, decay_h_minus=true]}
  hplus-3-moving: {settings: [h_plus=-3, h_minus=-6, decay_h_plus=true, decay_h_minus=true]}
  hplus3-static: {settings: [h_plus=3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]}
out: bench/results/ablation_nav/SafetyCarGoal1-v0-round2
