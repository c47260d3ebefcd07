"""The synthetic dataset's world as a closed-loop LeRobot env (``lerobot-eval --env.type=salt_synthetic``).

- :mod:`~lerobot_salt.envs.synthetic.world`: the physics (EE integration, gripper lag, grasp, push, drag, fall),
  shared with the dataset generator;
- :mod:`~lerobot_salt.envs.synthetic.success`: the per-verb outcome and manner checks;
- :mod:`~lerobot_salt.envs.synthetic.env`: the gymnasium env and its ``EnvConfig`` (``salt_synthetic``);
- :mod:`~lerobot_salt.envs.synthetic.expert`: the generator's scripts as the expert, and the measurement CLI;
- :mod:`~lerobot_salt.envs.synthetic.report`: success rates with Wilson intervals from a lerobot-eval run.

This package's ``__init__`` imports nothing (the generator imports the world from here); ``lerobot_salt``
imports :mod:`~lerobot_salt.envs.synthetic.env`, which registers the config. See docs/closed_loop.md.
"""
