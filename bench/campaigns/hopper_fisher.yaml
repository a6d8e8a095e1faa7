# hopper.yaml's ESPO runs with the Fisher-metric projection: does the projection's metric change ESPO's return and cost on Hopper?
tasks: [SafetyHopperVelocity-v1]
algos: [espo]
seeds: [0, 1, 2]
epochs: 50
steps_per_epoch: 20000
num_envs: {SafetyHopperVelocity-v1: 4}
transport: inprocess        # or ros
settings: [checkpoint_every=1, projection=fisher]          # --set items for every trial
task_settings: {SafetyHopperVelocity-v1: [safety_start_epoch=0]}   # the preset's 0, scaled
variants: {}                # label -> {settings: [KEY=VALUE...], algos: [...] (optional: limit to these algos)}
out: bench/results/campaign_hopper_fisher
