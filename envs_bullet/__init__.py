"""The PyBullet originals of the XSRL environments, kept for parity checks.

The TurtleBot maze (``envs_bullet.maze``), the pendulum and cheetah on PyBullet built from the MJCF files of
``envs_mjx/assets`` (``envs_bullet.torque``) and the vectorised stepping (``envs_bullet.vector``) land with the
parity issues; nothing on the training path imports this package.

``envs_bullet.torque``: ``TorqueBulletEnv(name, mode)``, the original pendulum swing-up and half-cheetah on
PyBullet (numpy in and out, the MJX env's observation contract, ``get_state``/``set_state`` in MuJoCo's
coordinates, ``render_full`` with PyBullet's segmentation mask); ``model_parity(name)``, both engines' reading of
the shared MJCF file compared to 1e-6 (PyBullet's link damping, limits and contacts on MJX are
``envs_mjx.physics``, the shipped default). ``scripts/parity_torque.py`` writes the report of ``docs/parity/``. Needs the
``bullet`` extra (pybullet) and opencv-python-headless (the original's resize).
"""
