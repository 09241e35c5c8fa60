# DAgger of the best tuned keypoint law of the steps (ibvs_gym.rl.imitation) into the set policy over
# KeypointServo-v0's correspondences (ppo.policy: set, ibvs_gym.rl.sets), on the features part's steps tier:
# the textured relief no plane holds, the front end fitting the essential matrix (env_kwargs, as STEPS_TIERS in
# ibvs_gym.benchmark.features). The teacher is keypoint IBVS mean at the essential matrix's depths, the law
# tuned best there, at its tuned gain 32 (ibvs_gym/data/tuned_baselines_KeypointServo-v0.json). The same
# learner as configs/dagger_keypoints.yaml, which trained on the plane: round 0 clones the law, rounds 1-4 let
# the learner drive with probability 1 - 0.5 ** k, every observation labelled with the law's action. The
# budget rule of the keypoint learners: 100 k env-steps a seed, 5 seeds, all of it imitation.
ibvs_gym/KeypointServo-v0:
  total_timesteps: 100000
  env_kwargs: {scene: steps, model: essential}
  validation_tier: nominal
  eval_every: 50000
  eval_episodes: 40
  checkpoint_every: 50000
  imitation:
    teacher: keypoint IBVS mean (essential depths)
    teacher_gain: 32.0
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
