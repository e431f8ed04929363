"""What predicts and what moves the arm.

- ``rollout``: the ``Rollout`` protocol between MPPI and a model, the integrator, and the registry
  (``make_rollout``) that builds any of them by name.
- ``newton`` / ``newton_arm``: rollouts and arm models in Newton physics.
- ``learned``: RM-DeSKO and the baselines as rollouts.
- ``simulation``: the simulated noisy arm the closed loop drives.
- ``collect``: data collection for training the learned models.
"""
