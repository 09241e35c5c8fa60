# PPO hyperparameters keyed by env id (loaded by ibvs_gym.rl.config.load_config; unknown keys are
# rejected). Tuned on PointServo-v0 nominal: 100 % validation success by 0.64 M steps, seed 0.
ibvs_gym/PointServo-v0:
  total_timesteps: 1000000
  env_kwargs: {}
  residual: false
  eval_every: 200000
  eval_episodes: 500
  checkpoint_every: 200000
  ppo:
    n_envs: 512
    n_steps: 32
    batch_size: 4096
    n_epochs: 10
    learning_rate: 5.0e-4
    learning_rate_schedule: linear
    gamma: 0.98
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
    net_arch: [256, 256]
    log_std_init: -1.0
    error_scale: 800.0
    normalize_reward: true

ibvs_gym/PointTracking-v0:
  total_timesteps: 1000000
  ppo:
    n_envs: 512
    n_steps: 32
    batch_size: 4096
    learning_rate: 5.0e-4
    learning_rate_schedule: linear
    gamma: 0.98
    net_arch: [256, 256]

# The MuJoCo arm (physics mode), PointServo's hyperparameters with fewer sub-envs: the arms step at
# about 2000 env-steps/s on this machine (PointServo: 2.5 M), so 128 envs x 32 steps a rollout.
ibvs_gym/ArmServo-v0:
  total_timesteps: 500000
  env_kwargs: {}
  residual: false
  eval_every: 100000
  eval_episodes: 200
  checkpoint_every: 100000
  ppo:
    n_envs: 128
    n_steps: 32
    batch_size: 4096
    n_epochs: 10
    learning_rate: 5.0e-4
    learning_rate_schedule: linear
    gamma: 0.98
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
    net_arch: [256, 256]
    log_std_init: -1.0
    error_scale: 800.0
    normalize_reward: true
