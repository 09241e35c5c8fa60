# PPO on PointServo-v0 nominal in well under a minute of one core (issue 23: >= 95 % validation success
# in <= 60 s of wall time). Where the time went with configs/ppo.yaml (measured, seed 0, 200 k steps):
# 85 s of 89 in the updates (10 epochs of [256, 256] networks), 4.7 s in the rollouts of the native
# vector env. A [64, 64] network, 5 epochs and twice the learning rate learn the task in about as many
# steps (every seed of five at 100 % by 0.6 M) at 25 k steps/s instead of 2.2 k. The learning part of
# the benchmark reads these runs' curves, wall time included (checkpoints/PointServo-v0/fast).
ibvs_gym/PointServo-v0:
  total_timesteps: 1000000
  env_kwargs: {}
  residual: false
  eval_every: 100000
  eval_episodes: 500
  checkpoint_every: 200000
  ppo:
    n_envs: 512
    n_steps: 32
    batch_size: 4096
    n_epochs: 5
    learning_rate: 1.0e-3
    learning_rate_schedule: linear
    gamma: 0.98
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.0
    vf_coef: 0.5
    max_grad_norm: 0.5
    net_arch: [64, 64]
    log_std_init: -1.0
    error_scale: 800.0
    normalize_reward: true
