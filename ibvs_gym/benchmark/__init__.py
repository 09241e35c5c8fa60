"""The ibvs-gym benchmark (``make benchmark``; the command line is ``agents/benchmark.py``, ``ibvs_gym.benchmark.cli``).

Five parts, each printed and written into its own folder under ``--out`` (default ``results/``). A run
stages its parts beside ``--out`` and replaces only the parts it ran at the end; it refuses an ``--out``
that holds a file no benchmark run wrote, and a second run on the same ``--out`` while the first holds
its lock (``ibvs_gym._io.results_folder``):

1. ``analytic``: every IBVS variant and PBVS servo the published cases (ViSP's tutorial-ibvs-4pts
   starts, Chaumette's pure rotations about the optical axis) and a seeded sample of random start
   poses in the kinematic simulator: converged or why not, iterations, final error, largest depth,
   camera path length (``analytic/report.md``, ``analytic/runs.json``).
2. ``env``: the baseline policies, a zero-action reference and the shipped PPO and residual PPO
   checkpoints through ``PointServoVectorEnv`` on every scenario tier, with paired seeds (every policy
   sees the same episodes; evaluation seeds start at 10**6, training seeds stay below): success (95 %
   Wilson interval, or for the learned policies the IQM over training seeds with rliable's bootstrap
   interval), steps to converge, final pixel error, failure reasons, depth excursion, path length
   against the straight line, control effort, the goal check, and plots (``env/report.md``,
   ``env/episodes.csv``, ``env/episodes.json``, ``env/plots/``).
3. ``robustness``: success against each noise source's level (``robustness/``).
4. ``arm``: the MuJoCo envs (ArmServo-v0, EyeToHand-v0): the baselines tuned on the arm, the shipped
   PointServo PPO zero-shot, the PPO trained on the arm, IBVS from rendered features; success, steps,
   final error and the failures by reason (``arm/report.md``, ``arm/episodes.csv``).
5. ``features``: the envs of the other visual features (LineServo-v0: the target's edges as image
   lines; EllipseServo-v0: circles seen as ellipses; MomentServo-v0: the image moments of its region;
   homography-based servoing on PointServo-v0; StereoServo-v0: a stereo pair, the depths from the
   disparity) with their analytic baselines, tuned on the tuning seeds first (``features/report.md``,
   ``features/episodes.csv``).

Usage: ``.venv/bin/python agents/benchmark.py [--parts analytic,env,robustness,arm,features] [--episodes 200]
[--seed 0]``
"""
