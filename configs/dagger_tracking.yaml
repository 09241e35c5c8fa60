# DAgger of the best tuned law of the moving-target tier (ibvs_gym.rl.imitation): the assumption tiers'
# tracking_noisy (the target moves, seen through the noisy sensor, success at the last step), whose best
# tuned law is IBVS tracking integral at its tuned gain 4 (ibvs_gym/data/tuned_baselines.json). Round 0
# clones the law (it drives every sub-env), rounds 1-3 let the learner drive with probability
# 1 - 0.5 ** k, every observation labelled with the law's action. The whole budget is imitation: the
# assumption tiers' rule, 2 M env-steps a seed, 5 seeds; memory as configs/ppo_history.yaml (the last 4
# observations), the same network.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  tiers: {tracking_noisy: 1}
  validation_tier: tracking_noisy
  eval_every: 400000
  eval_episodes: 500
  checkpoint_every: 400000
  imitation:
    teacher: IBVS tracking integral
    teacher_gain: 4.0
    timesteps: 2000000
    rounds: 4
    beta_decay: 0.5
    epochs: 2
    batch_size: 4096
    learning_rate: 1.0e-3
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
