# PPO trained on the tiers that separate the methods (ibvs_gym.envs.scenarios.SEPARATING_TIERS) with
# nominal beside them: 128 nominal, 192 large_rotation_noisy and 192 flip_noisy sub-envs; otherwise
# configs/ppo.yaml. Validation (learning_curve.csv) on flip_noisy, the harder of the two.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  tiers: {nominal: 0.25, large_rotation_noisy: 0.375, flip_noisy: 0.375}
  validation_tier: flip_noisy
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
