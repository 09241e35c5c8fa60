"""Learning agents: PPO configs, training with checkpoints and resume, residual PPO, sweeps.

Needs the ``rl`` extra (stable-baselines3 and torch); the rest of ibvs_gym does not import this.
"""
