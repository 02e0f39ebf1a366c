"""RL-augmented interaction sampling (the paper's pick-up data): a single-gripper prior chooses the
contact points, a PPO policy (rsl-rl) chooses the two gripper orientations.

Modules (the scenes of a round come from :class:`dualwarp.trials.SceneBatch`): :mod:`~dualwarp.rl.prior` (the
Where2Act-style single-gripper prior and the contact-pair sampler), :mod:`~dualwarp.rl.env` (the
rsl-rl ``VecEnv`` and the reward), :mod:`~dualwarp.rl.policy` (PPO configuration, training,
checkpoints), :mod:`~dualwarp.rl.collect` (the RL round source and its command line).
"""
