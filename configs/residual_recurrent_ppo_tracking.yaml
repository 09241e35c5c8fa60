# Residual PPO on the best tuned law of the moving-target tier with an LSTM's memory: configs/
# residual_ppo_tracking.yaml (the applied action clip(a_law + 0.3 a_agent, -1, 1) on IBVS tracking integral
# at its tuned gain 4, whose estimate restarts with each episode; tracking_noisy with nominal beside it)
# with memory over the whole episode, an LSTM of 128 units before the actor's and the critic's MLPs, in
# place of the last 4 observations. The mean has the error-gain form with a memory head
# (rl.recurrent.ErrorGainRecurrentPolicy): the residual vanishes at the goal but for what the memory asks
# there. The assumption tiers' rule: 2 M env-steps a seed, 5 seeds; 5 epochs a rollout instead of 10, as
# configs/recurrent_ppo_tracking.yaml, to keep a seed's CPU time within the rule.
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
    n_epochs: 5
    learning_rate: 5.0e-4
    learning_rate_schedule: linear
    gamma: 0.98
    net_arch: [256, 256]
    log_std_init: -1.0
    policy: error_gain
    lstm_hidden_size: 128
