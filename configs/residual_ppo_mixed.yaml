# Residual PPO (clip(a_IBVS + 0.3 a_agent)) trained on the mixture of configs/ppo_mixed.yaml.
ibvs_gym/PointServo-v0:
  total_timesteps: 1000000
  residual: true
  residual_scale: 0.3
  tiers: {nominal: 0.5, large_rotation: 0.25, noisy: 0.25}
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
