# Settings for the two-link arm (espo train --config examples/two_link_arm/train.yaml):
# 200-step episodes, so an update of 4000 samples over 4 envs finishes 5 episodes per env.
epochs: 40
steps_per_epoch: 4000
num_envs: 4
h_plus: 2.0
h_minus: -2.0
