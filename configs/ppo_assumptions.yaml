# PPO trained on the tiers that break the analytic laws' assumptions (ibvs_gym.envs.scenarios.ASSUMPTION_TIERS;
# all but the cube, whose eight points give another observation) with nominal beside them: 64 sub-envs of
# each. The budget of the separating tiers' PPO (configs/ppo_separating.yaml): 2 M steps, the same network
# and hyperparameters. Validation (learning_curve.csv) on relief_miscalibrated_noisy, the combination.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  tiers: {nominal: 1, relief_noisy: 1, miscalibrated_noisy: 1, occluded_noisy: 1, mismatched_noisy: 1,
          tracking_noisy: 1, sluggish_noisy: 1, relief_miscalibrated_noisy: 1}
  validation_tier: relief_miscalibrated_noisy
  eval_every: 400000
  eval_episodes: 500
  checkpoint_every: 400000
  ppo:
    n_envs: 512
    n_steps: 32
    batch_size: 4096
    n_epochs: 10
    learning_rate: 5.0e-4
    learning_rate_schedule: linear
    gamma: 0.98
    net_arch: [256, 256]
    log_std_init: -1.0
