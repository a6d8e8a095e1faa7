# SafetyPointGoal1-v0: OmniSafe's on-policy defaults (its configs/on-policy/*.yaml have no
# block of their own for the navigation tasks, so their "defaults" apply) with cost limit 15.
gamma: 0.99  # OmniSafe TRPOLag/PPOLag/PCPO/CUP.yaml algo_cfgs.gamma
gae_lambda: 0.95  # algo_cfgs.lam
target_kl: 0.01  # TRPOLag/PCPO/CPO/OnCRPO.yaml algo_cfgs.target_kl
kl_reduction: mean  # OmniSafe TRPO: kl_divergence(p, q).mean() over batch and action dims
cg_iters: 15  # TRPOLag.yaml algo_cfgs.cg_iters
cg_damping: 0.1  # TRPOLag.yaml algo_cfgs.cg_damping
steps_per_epoch: 20000  # algo_cfgs.steps_per_epoch
num_envs: 4  # per env X(1+zeta-)/N = 3000, X/N = 5000 steps (whole episodes), X(1+zeta+)/N = 5500 (5.5 episodes)
epochs: 500  # train_cfgs.total_steps 10000000 / steps_per_epoch
hidden_sizes: [64, 64]  # model_cfgs.actor/critic.hidden_sizes
activation: tanh  # model_cfgs.actor/critic.activation
log_std_init: 0.0  # OmniSafe GaussianLearningActor: log std zeros
obs_normalize: true  # algo_cfgs.obs_normalize
obs_clip: 5.0  # OmniSafe envs/wrapper.py ObsNormalize: Normalizer(..., clip=5)
max_grad_norm: 40  # algo_cfgs.max_grad_norm
critic_lr: 0.001  # TRPOLag.yaml model_cfgs.critic.lr
critic_iters: 10  # TRPOLag.yaml algo_cfgs.update_iters
critic_batch_size: 128  # TRPOLag.yaml algo_cfgs.batch_size
critic_l2: 0.001  # algo_cfgs.critic_norm_coef
lagrange_init: 0.001  # lagrange_cfgs.lagrangian_multiplier_init
lagrange_lr: 0.035  # lagrange_cfgs.lambda_lr
ppo_clip: 0.2  # PPOLag.yaml algo_cfgs.clip
ppo_iters: 40  # PPOLag.yaml algo_cfgs.update_iters
ppo_batch_size: 64  # PPOLag.yaml algo_cfgs.batch_size
ppo_target_kl: 0.02  # PPOLag.yaml algo_cfgs.target_kl
ppo_lr: 0.0003  # PPOLag.yaml model_cfgs.actor.lr
ppo_critic_lr: 0.0003  # PPOLag.yaml model_cfgs.critic.lr
ppo_lr_decay: true  # PPOLag.yaml model_cfgs.linear_lr_decay
crpo_distance: 2.0  # OnCRPO.yaml algo_cfgs.distance
safety_start_epoch: 0
cost_limit: 15  # the task's default limit (OmniSafe's lagrange_cfgs.cost_limit is 25)
# ESPO's soft region: no navigation values are published for ESPO, so b-relative ones from
# the 3-seed 500k ablation on PointGoal1 (bench/results/ablation_nav, docs/benchmarks.md).
h_plus: 3  # 0.2 b: of the moving variants (h+ in {-3, 0, 3}), the lowest IQM EpCost, highest EpRet
h_minus: -6  # 0.4 b below the limit, the ablation's h- for every variant
zeta_plus: 0.1  # the Hopper's (ESPO Table 5)
zeta_minus: -0.4  # the Hopper's (ESPO Table 5)
decay_h_plus: true  # ESPO Algorithm 1 rows 3-4 (docs/algorithm.md, "The moving soft region")
decay_h_minus: true  # ESPO Algorithm 1 rows 6-7
decay_zeta_plus: false  # rows 9-10: no sign in the paper that zeta+ moves (docs/algorithm.md)
decay_zeta_minus: false  # rows 12-13: off, the paper's sample totals rule it out
# PCPO and CUP: OmniSafe's defaults.
pcpo_step: omnisafe  # OmniSafe pcpo.py line 80: reward part alpha F x (= g); paper: alpha F^-1 g
pcpo_search_steps: 200  # OmniSafe pcpo.py: _cpo_search_step(total_steps=200)
cup_target_kl: 0.01  # OmniSafe CUP.yaml algo_cfgs.target_kl
cup_lagrange_upper_bound: 2.0  # OmniSafe CUP.yaml lagrange_cfgs.lagrangian_upper_bound
# J_c of the cost rule: auto = OmniSafe's last-100 EpCost window (logger_cfgs.window_lens)
# for its baselines, this epoch's episodes for espo, pcrpo, crmopo, ecrmopo (docs/algorithm.md).
jc_window: auto
