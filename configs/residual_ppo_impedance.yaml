# Residual PPO on ImpedanceServo-v0: the applied action is clip(a_law + 0.3 a_agent, -1, 1), the vision-impedance
# law at its parameters tuned on the noisy tier underneath (ibvs_gym.rl.residual.CONTACT_BASE), on the four tiers
# mixed; otherwise configs/ppo_impedance.yaml: an MLP over the re-expressed observation (ppo.policy contact,
# ibvs_gym.rl.contact). The budget rule of the contact task
# (ibvs_gym.benchmark.contact: CONTACT_BUDGET_STEPS env-steps a seed, 5 seeds), the same for every learner of it.
# 128 envs x 64 steps a rollout: the arm with its 500 Hz impedance steps at about 4,000 env-steps/s on one core.
ibvs_gym/ImpedanceServo-v0:
  total_timesteps: 1000000
  residual: true
  residual_scale: 0.3
  residual_base: vision-impedance (tuned on noisy)
  tiers: {nominal: 1, noisy: 1, compliant: 1, compliant_noisy: 1}
  validation_tier: noisy
  eval_every: 200000
  eval_episodes: 100
  checkpoint_every: 200000
  ppo:
    policy: contact
    n_envs: 128
    n_steps: 64
    batch_size: 2048
    n_epochs: 10
    learning_rate: 3.0e-4
    learning_rate_schedule: linear
    gamma: 0.99
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.0
    net_arch: [256, 256]
    log_std_init: -1.0
    error_scale: 200.0
    normalize_reward: true
