# DAgger of the best tuned keypoint law (ibvs_gym.rl.imitation) into the set policy over KeypointServo-v0's
# correspondences (ppo.policy: set, ibvs_gym.rl.sets): the features part's two keypoint tiers side by side,
# the teacher keypoint IBVS mean at the homography's depths, the law tuned best on nominal and 0.1 step behind
# the best on large_rotation (PBVS on the decomposed homography), at 16: its tuned gain on large_rotation, the
# validation tier, and within 0.1 step of its tuned gain's (32) on nominal
# (ibvs_gym/data/tuned_baselines_KeypointServo-v0.json, every one of these laws at 100 % there). Round 0 clones the law, rounds 1-4 let the learner
# drive with probability 1 - 0.5 ** k, every observation labelled with the law's action. The budget rule of the
# keypoint learners: 100 k env-steps a seed (a render and a keypoint front end a step; the first two seeds took
# 1623 and 1640 s of wall time, side by side with two other processes on the two cores), 5 seeds, all of it
# imitation.
ibvs_gym/KeypointServo-v0:
  total_timesteps: 100000
  tiers: {nominal: 1, large_rotation: 1}
  validation_tier: large_rotation
  eval_every: 50000
  eval_episodes: 40
  checkpoint_every: 50000
  imitation:
    teacher: keypoint IBVS mean (homography depths)
    teacher_gain: 16.0
    timesteps: 100000
    rounds: 5
    beta_decay: 0.5
    epochs: 10
    batch_size: 512
    learning_rate: 1.0e-3
  ppo:
    n_envs: 16
    n_steps: 64
    batch_size: 256
    n_epochs: 5
    net_arch: [64, 64]
    log_std_init: -1.0
    error_scale: 138.6
    policy: set
