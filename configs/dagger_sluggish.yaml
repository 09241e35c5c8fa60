# DAgger of the best tuned law of the plant that is not first-order (ibvs_gym.rl.imitation): the assumption
# tiers' sluggish_noisy (3 steps of action latency, acceleration limits, large rotations, the noisy
# sensor), whose best tuned law is 2.5D hybrid at its tuned gain 2 (ibvs_gym/data/tuned_baselines.json),
# where PPO with history learned next to nothing. Round 0 clones the law, rounds 1-3 let the learner drive
# with probability 1 - 0.5 ** k, every observation labelled with the law's action. The whole budget is
# imitation: the assumption tiers' rule, 2 M env-steps a seed, 5 seeds; memory as configs/ppo_history.yaml
# (the last 4 observations: the law's commands still in the pipe), the same network.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  tiers: {sluggish_noisy: 1}
  validation_tier: sluggish_noisy
  eval_every: 400000
  eval_episodes: 500
  checkpoint_every: 400000
  imitation:
    teacher: 2.5D hybrid
    teacher_gain: 2.0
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
