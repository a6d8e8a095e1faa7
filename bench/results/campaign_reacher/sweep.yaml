# written by espo sweep: the sweep as it ran
tasks: [SafetyReacher-v4]
algos: [espo, pcrpo, crpo]
seeds: [0, 1, 2]
epochs: 63
steps_per_epoch: 16000
num_envs: {SafetyReacher-v4: 8}
transport: inprocess
settings: [checkpoint_every=1]
task_settings:
  SafetyReacher-v4: [safety_start_epoch=5]
variants: {}
out: bench/results/campaign_reacher
trials:
- name: SafetyReacher-v4-espo-s0
  task: SafetyReacher-v4
  algo: espo
  seed: 0
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-espo-s1
  task: SafetyReacher-v4
  algo: espo
  seed: 1
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-espo-s2
  task: SafetyReacher-v4
  algo: espo
  seed: 2
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-pcrpo-s0
  task: SafetyReacher-v4
  algo: pcrpo
  seed: 0
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-pcrpo-s1
  task: SafetyReacher-v4
  algo: pcrpo
  seed: 1
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-pcrpo-s2
  task: SafetyReacher-v4
  algo: pcrpo
  seed: 2
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-crpo-s0
  task: SafetyReacher-v4
  algo: crpo
  seed: 0
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-crpo-s1
  task: SafetyReacher-v4
  algo: crpo
  seed: 1
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
- name: SafetyReacher-v4-crpo-s2
  task: SafetyReacher-v4
  algo: crpo
  seed: 2
  num_envs: 8
  variant: ''
  settings: [checkpoint_every=1, checkpoint_every=1, safety_start_epoch=5]
