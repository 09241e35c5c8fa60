# Residual PPO: the applied action is clip(a_IBVS + residual_scale * a_agent, -1, 1), IBVS current
# with gain 1 underneath (ibvs_gym.rl.residual). Same PPO settings as configs/ppo.yaml.
ibvs_gym/PointServo-v0:
  total_timesteps: 1000000
  residual: true
  residual_scale: 0.3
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
    net_arch: [256, 256]
    log_std_init: -1.0
