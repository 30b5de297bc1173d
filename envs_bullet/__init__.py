"""The PyBullet originals of the XSRL environments, kept for parity checks.

The TurtleBot maze (``envs_bullet.maze``), the pendulum and cheetah on PyBullet built from the MJCF files of
``envs_mjx/assets`` (``envs_bullet.torque``) and the vectorised stepping (``envs_bullet.vector``) land with the
parity issues; nothing on the training path imports this package.
"""
