# SAC (stable-baselines3's, ibvs_gym.rl.sac) on the tiers that break the analytic laws' assumptions, with
# nominal beside them: the mixture and validation tier of configs/ppo_assumptions.yaml, 8 sub-envs of each.
# The assumption tiers' budget rule: 2 M env-steps a seed, 5 seeds. An update of SAC costs what a few
# thousand env-steps do here, so the rule's CPU time sets the updates: 2 gradient steps of 256 transitions
# every vector step of 64 (62,500 in all), a [128, 128] network (the [256, 256] one's updates take 1.6 times as
# long), the entropy coefficient tuned from 0.005 (from SB3's 0.1 the entropy bonus outweighs the progress
# reward for the first ~10 k updates). The error-gain actor (zero action at the goal), PPO's discount.
ibvs_gym/PointServo-v0:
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
