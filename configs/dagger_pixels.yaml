# DAgger of a privileged teacher into the pixel policy over KeypointServoImages-v0's image pairs (ppo.policy:
# pixels, ibvs_gym.rl.pixels): a CNN front end finds the target's four points in the current and the desired
# image, and IBVS with the mean interaction matrix servoes on what it found. The teacher is PointServo's IBVS
# mean on the true points of the same task (the env's point_observation, never the student's), at 25: its tuned
# gain on PointServo-v0's nominal tier (ibvs_gym/data/tuned_baselines.json; lambda dt = 1, the deadbeat gain),
# which the student's law starts from. Round 0 drives with the teacher, rounds 1-4 let the student drive with
# probability 1 - 0.5 ** k; every image is labelled with the true points, and the front end is fitted on all of
# them after each round (2 passes). The features part's two image tiers side by side. The budget rule of the
# keypoint learners: 100 k env-steps a seed (a render a step), 5 seeds, all of it imitation.
ibvs_gym/KeypointServoImages-v0:
  total_timesteps: 100000
  tiers: {nominal: 1, near: 1}
  validation_tier: nominal
  eval_every: 50000
  eval_episodes: 40
  checkpoint_every: 50000
  imitation:
    teacher: IBVS mean
    teacher_gain: 25.0
    timesteps: 100000
    rounds: 5
    beta_decay: 0.5
    epochs: 2
    batch_size: 128
    learning_rate: 1.0e-3
  ppo:
    n_envs: 16
    n_steps: 64
    batch_size: 256
    n_epochs: 5
    net_arch: [64, 64]
    log_std_init: -1.0
    policy: pixels
