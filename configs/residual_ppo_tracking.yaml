# Residual PPO on the best tuned law of the moving-target tier: the assumption tiers' tracking_noisy (the
# target moves, seen through the noisy sensor, success at the last step), where the best tuned law, IBVS
# tracking integral at its tuned gain 4 (ibvs_gym/data/tuned_baselines.json), solves 16.5 % of its tuning
# episodes. The applied action is clip(a_law + 0.3 a_agent, -1, 1); the law's estimate restarts with each
# episode. Memory as configs/ppo_history.yaml (the last 4 observations), nominal beside it; the budget and
# hyperparameters of the assumption tiers' learners: 2 M steps, the same network, the same rule.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  residual: true
  residual_scale: 0.3
  residual_base: IBVS tracking integral
  residual_gain: 4.0
  tiers: {tracking_noisy: 3, nominal: 1}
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
