# DAgger of the tracking law into the recurrent error-gain policy, then RecurrentPPO from the clone: the
# assumption tiers' tracking_noisy (the target moves, seen through the noisy sensor, success at the last
# step). The first half of the budget is configs/dagger_recurrent_tracking.yaml's imitation (IBVS tracking
# integral at its tuned gain 4, 4 rounds, the LSTM fitted on each sub-env's history by truncated BPTT); the
# second half RecurrentPPO on the task's own reward, from the clone's weights, its critic fitted to the
# rollouts' returns and the LSTM states the clone reached (ibvs_gym.rl.imitation). Fine-tuning, not
# learning from scratch: a lower learning rate than configs/recurrent_ppo_tracking.yaml's and a narrower
# exploration (log_std -2, shrunk further near the goal), so that the first updates do not undo the clone.
# The assumption tiers' rule: 2 M env-steps a seed (both halves), 5 seeds.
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
    timesteps: 1000000
    rounds: 4
    beta_decay: 0.5
    epochs: 2
    batch_size: 4096
    learning_rate: 1.0e-3
    sequence_length: 32
  ppo:
    n_envs: 512
    n_steps: 32
    batch_size: 4096
    n_epochs: 5
    learning_rate: 1.0e-4
    gamma: 0.98
    net_arch: [256, 256]
    log_std_init: -2.0
    policy: error_gain
    lstm_hidden_size: 128
