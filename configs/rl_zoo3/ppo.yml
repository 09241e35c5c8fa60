# rl-zoo3 hyperparameters for ibvs-gym (rl-zoo3's own format), e.g.
#   python -m rl_zoo3.train --algo ppo --env ibvs_gym/PointServo-v0 --gym-packages ibvs_gym -conf configs/rl_zoo3/ppo.yml
# rl-zoo3 builds a DummyVecEnv of gym.make envs, so it trains slower than agents/train_ppo.py on the
# native vector env; the settings follow configs/ppo.yaml scaled to 16 envs.
ibvs_gym/PointServo-v0:
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  learning_rate: lin_5e-4
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  policy_kwargs: "dict(net_arch=[256, 256], log_std_init=-1.0)"

ibvs_gym/PointTracking-v0:
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 1024
  learning_rate: lin_5e-4
  gamma: 0.98
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  policy_kwargs: "dict(net_arch=[256, 256], log_std_init=-1.0)"
