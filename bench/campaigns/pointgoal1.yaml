# SafetyPointGoal1-v0, 100 x 20000 (2M samples): samples to EpRet 3.7 within b = 15 against PCPO, CUP and PPO-Lagrangian (the rebuttal's Table 1)
tasks: [SafetyPointGoal1-v0]
algos: [espo, pcpo, cup, ppo_lag]
seeds: [0, 1, 2]
epochs: 100
steps_per_epoch: 20000
num_envs: {SafetyPointGoal1-v0: 4}
transport: inprocess        # or ros
settings: [checkpoint_every=1]          # --set items for every trial
task_settings: {SafetyPointGoal1-v0: [safety_start_epoch=0]}   # the preset's 0, scaled
variants: {}                # label -> {settings: [KEY=VALUE...], algos: [...] (optional: limit to these algos)}
out: bench/results/campaign_nav
