# SAC with hindsight experience replay on PointServoGoal-v0 (ibvs_gym.rl.goal): the goal env's sparse reward
# (0 within the 2 px tolerance, else -1, from the observed goals) learnt with 4 relabelled goals a transition
# (the "future" strategy), on the mixture of configs/sac_assumptions.yaml and its budget, network and
# updates; no reward normalisation (HER rewards its relabelled goals with the raw sparse reward). The
# policy reads PointServo's observation at evaluation, its goal the observation's desired features.
ibvs_gym/PointServoGoal-v0:
  total_timesteps: 2000000
  tiers: {nominal: 1, relief_noisy: 1, miscalibrated_noisy: 1, occluded_noisy: 1, mismatched_noisy: 1,
          tracking_noisy: 1, sluggish_noisy: 1, relief_miscalibrated_noisy: 1}
  validation_tier: relief_miscalibrated_noisy
  eval_every: 400000
  eval_episodes: 500
  checkpoint_every: 400000
  sac:
    n_envs: 64
    buffer_size: 524288
    learning_starts: 16384
    batch_size: 256
    learning_rate: 3.0e-4
    gamma: 0.98
    tau: 0.005
    train_freq: 1
    gradient_steps: 2
    ent_coef_init: 0.005
    net_arch: [128, 128]
    normalize_reward: false
    her_goals: 4
