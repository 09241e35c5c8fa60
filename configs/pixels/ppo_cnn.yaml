# PPO with SB3's CnnPolicy (NatureCNN) on ArmServoPixels-v0's 112x84 RGB images, trained by
# agents/train_pixels.py (its own format, not the layout of configs/*.yaml). The budget is what this
# machine (2 cores, no GPU) allows in about a quarter of an hour: the env renders and steps MuJoCo at
# a few hundred steps/s, and the CNN's updates cost more than the env. The README reports the result at this budget next to IBVS from rendered features.
env_id: ibvs_gym/ArmServoPixels-v0
env_kwargs: {}
total_timesteps: 100000
n_envs: 8
n_steps: 256
batch_size: 256
n_epochs: 4
learning_rate: 3.0e-4
gamma: 0.98
gae_lambda: 0.95
clip_range: 0.2
ent_coef: 0.0
log_std_init: -1.0
eval_episodes: 100
