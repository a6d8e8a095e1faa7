# SafetyReacher-v4, 63 x 16000 (12.6% of the preset's 8M): does ESPO use fewer samples than PCRPO and CRPO at their return and cost (paper Table 1)?
tasks: [SafetyReacher-v4]
algos: [espo, pcrpo, crpo]
seeds: [0, 1, 2]
epochs: 63
steps_per_epoch: 16000
num_envs: {SafetyReacher-v4: 8}
transport: inprocess        # or ros
settings: [checkpoint_every=1]          # --set items for every trial
task_settings: {SafetyReacher-v4: [safety_start_epoch=5]}   # the preset's 40 of 500 epochs, scaled to 63
variants: {}                # label -> {settings: [KEY=VALUE...], algos: [...] (optional: limit to these algos)}
out: bench/results/campaign_reacher
