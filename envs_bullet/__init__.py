"""The PyBullet originals of the XSRL environments, kept for parity checks.

The TurtleBot maze (``envs_bullet.maze``), the pendulum and cheetah on PyBullet built from the MJCF files of
``envs_mjx/assets`` (``envs_bullet.torque``) and the vectorised stepping (``envs_bullet.vector``) land with the
parity issues; the training path imports it only for ``env=maze_bullet``.

``envs_bullet.adapter``: the PyBullet maze behind the contract the trainer asks of an env (``HostEnv``, with the
JAX maze's ``Offers``), for ``xsrl_jax.train env=maze_bullet``.

``envs_bullet.torque``: ``TorqueBulletEnv(name, mode)``, the original pendulum swing-up and half-cheetah on
PyBullet (numpy in and out, the MJX env's observation contract, ``get_state``/``set_state`` in MuJoCo's
coordinates, ``render_full`` with PyBullet's segmentation mask); ``envs_bullet.model_parity.model_parity(name)``,
both engines' reading of the shared MJCF file compared to 1e-6 (PyBullet's link damping, limits and contacts on MJX
are ``envs_mjx.physics``: the pendulum's default, the cheetah's options). ``scripts/parity_torque.py`` writes the
parity report (``--out docs/parity``: the committed one). Needs the ``bullet`` extra (pybullet) and
opencv-python-headless (the original's resize).
"""
