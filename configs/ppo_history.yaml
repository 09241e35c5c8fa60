# PPO with memory on the assumption tiers whose state a single observation does not hold: the last 4
# observations side by side (ppo.frames, SB3's VecFrameStack) on the moving target under noise, the
# delayed and acceleration-limited plant, and the occluder that hides a point for contiguous steps, with
# nominal beside them. The budget and hyperparameters of the assumption tiers' PPO
# (configs/ppo_assumptions.yaml): 2 M steps, the same network, the same rule. Validation on tracking_noisy.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  tiers: {nominal: 1, tracking_noisy: 1, sluggish_noisy: 1, occluded_noisy: 1}
  validation_tier: tracking_noisy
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
    frames: 4
