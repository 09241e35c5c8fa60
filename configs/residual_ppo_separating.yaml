# Residual PPO on the separating tiers of configs/ppo_separating.yaml. The base is the analytic law
# that does best on both separating tiers together: IBVS mean at its tuned gain 8 (75.5 % on
# large_rotation_noisy and on flip_noisy in ibvs_gym/data/tuned_baselines.json); the applied action is
# clip(a_IBVS + 0.3 a_agent, -1, 1).
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  residual: true
  residual_scale: 0.3
  residual_base: IBVS mean
  residual_gain: 8.0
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
