# Recurrent PPO on the moving target under the noisy sensor (the assumption tiers' tracking_noisy, whose
# episodes never end on success: success at the last step): memory over the whole episode, an LSTM of 128
# units before the actor's and the critic's MLPs (sb3-contrib's RecurrentPPO, ibvs_gym.rl.recurrent), in
# place of the 4 stacked frames of configs/ppo_history.yaml. The assumption tiers' budget rule: 2 M env-steps
# a seed, 5 seeds. Its updates cost more than a feed-forward network's (every rollout's sequences through the
# LSTM), so 5 epochs a rollout instead of 10 keep a seed within the rule's CPU time; the same network after
# the LSTM, learning rate, discount and exploration. The free (mlp) mean: the error-gain form needs the
# features at e = 0, which an LSTM's state has no counterpart of.
ibvs_gym/PointServo-v0:
  total_timesteps: 2000000
  tiers: {tracking_noisy: 1}
  validation_tier: tracking_noisy
  eval_every: 400000
  eval_episodes: 500
  checkpoint_every: 400000
  ppo:
    n_envs: 512
    n_steps: 32
    batch_size: 4096
    n_epochs: 5
    learning_rate: 5.0e-4
    learning_rate_schedule: linear
    gamma: 0.98
    net_arch: [256, 256]
    log_std_init: -1.0
    policy: mlp
    lstm_hidden_size: 128
