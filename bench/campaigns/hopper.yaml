# SafetyHopperVelocity-v1, 50 x 20000 (10% of the preset's 10M): ESPO's samples, return and cost against six baselines (paper Table 2)
tasks: [SafetyHopperVelocity-v1]
algos: [espo, pcrpo, crpo, pcpo, cup, trpo_lag, ppo_lag]
seeds: [0, 1, 2]
epochs: 50
steps_per_epoch: 20000
num_envs: {SafetyHopperVelocity-v1: 4}
transport: inprocess        # or ros
settings: [checkpoint_every=1]          # --set items for every trial
task_settings: {SafetyHopperVelocity-v1: [safety_start_epoch=0]}   # the preset's 0, scaled
variants: {}                # label -> {settings: [KEY=VALUE...], algos: [...] (optional: limit to these algos)}
out: bench/results/campaign_hopper
