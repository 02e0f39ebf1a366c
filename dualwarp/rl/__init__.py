"""RL-augmented interaction sampling (the paper's pick-up data): a single-gripper prior chooses the
contact points, a policy (rsl-rl PPO, or the cross-entropy method) turns and shifts the prior's
top-down grasps there.

Modules (the scenes of a round come from :class:`dualwarp.trials.SceneBatch`): :mod:`~dualwarp.rl.prior` (the
Where2Act-style single-gripper prior and the contact-pair sampler), :mod:`~dualwarp.rl.actions`
(raw actions to grasps: the bounded residual, the 6D option), :mod:`~dualwarp.rl.env` (the rsl-rl
``VecEnv``, its state and the reward), :mod:`~dualwarp.rl.policy` (PPO configuration, training, the
checkpoints of both optimizers), :mod:`~dualwarp.rl.cem` (the CEM alternative),
:mod:`~dualwarp.rl.collect` (the RL round source and its command line).
"""
