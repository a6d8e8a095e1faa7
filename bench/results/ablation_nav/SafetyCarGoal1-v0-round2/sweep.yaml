# written by espo sweep: the sweep as it ran
tasks: [SafetyCarGoal1-v0]
algos: [espo]
seeds: [0, 1, 2]
epochs: 25
steps_per_epoch: 20000
num_envs: {SafetyCarGoal1-v0: 4}
transport: inprocess
settings: [safety_start_epoch=0]
task_settings: {}
variants:
  hplus0-moving:
    settings: [h_plus=0, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
  hplus-3-moving:
    settings: [h_plus=-3, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
  hplus3-static:
    settings: [h_plus=3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]
out: /work/ablation4/sweeps/ablation_cg_round2
trials:
- name: SafetyCarGoal1-v0-espo-s0-e4-hplus0-moving
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 0
  num_envs: 4
  variant: hplus0-moving
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=0, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
- name: SafetyCarGoal1-v0-espo-s1-e4-hplus0-moving
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 1
  num_envs: 4
  variant: hplus0-moving
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=0, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
- name: SafetyCarGoal1-v0-espo-s2-e4-hplus0-moving
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 2
  num_envs: 4
  variant: hplus0-moving
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=0, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
- name: SafetyCarGoal1-v0-espo-s0-e4-hplus-3-moving
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 0
  num_envs: 4
  variant: hplus-3-moving
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=-3, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
- name: SafetyCarGoal1-v0-espo-s1-e4-hplus-3-moving
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 1
  num_envs: 4
  variant: hplus-3-moving
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=-3, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
- name: SafetyCarGoal1-v0-espo-s2-e4-hplus-3-moving
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 2
  num_envs: 4
  variant: hplus-3-moving
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=-3, h_minus=-6, decay_h_plus=true, decay_h_minus=true]
- name: SafetyCarGoal1-v0-espo-s0-e4-hplus3-static
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 0
  num_envs: 4
  variant: hplus3-static
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]
- name: SafetyCarGoal1-v0-espo-s1-e4-hplus3-static
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 1
  num_envs: 4
  variant: hplus3-static
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]
- name: SafetyCarGoal1-v0-espo-s2-e4-hplus3-static
  task: SafetyCarGoal1-v0
  algo: espo
  seed: 2
  num_envs: 4
  variant: hplus3-static
  settings: [checkpoint_every=1, safety_start_epoch=0, h_plus=3, h_minus=-6, decay_h_plus=false, decay_h_minus=false]
