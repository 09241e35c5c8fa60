# DAgger of the best tuned law of the moving-target tier into a recurrent network (ibvs_gym.rl.imitation,
# ibvs_gym.rl.imitation.fit_sequences): the assumption tiers' tracking_noisy, whose best tuned law is IBVS
# tracking integral at its tuned gain 4 (ibvs_gym/data/tuned_baselines.json). The law holds an integrator
# over the episode, which the 4 stacked frames of configs/dagger_tracking.yaml do not let a feed-forward
# clone rebuild; here the student has an LSTM of 128 units before the actor's and the critic's MLPs (as
# configs/recurrent_ppo_tracking.yaml), fitted on every sub-env's history in time order by truncated
# backpropagation through time over chunks of 32 steps. Its mean has the error-gain form with a memory head
# (rl.recurrent.ErrorGainRecurrentPolicy): exact at the goal, as the feed-forward clone's, but for what the
# memory asks there (the law's -L^+ d^); with the free mean (policy: mlp) a probe's clone stopped several
# pixels from the goal, as ErrorGainPolicy's docstring describes. The same rounds as configs/dagger_tracking.yaml; the whole
# budget is imitation: the assumption tiers' rule, 2 M env-steps a seed, 5 seeds.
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
    sequence_length: 32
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
    policy: error_gain
    lstm_hidden_size: 128
