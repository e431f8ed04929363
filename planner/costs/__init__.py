"""The MPPI cost and its terms.

- ``terms``: goal, orientation, smoothness and limit terms, the end-effector FK helper and the
  ``PlannerCost`` that sums everything.
- ``risk``: the risk-contour collision term (sampled risk grid or exact polynomials).
- ``contact``: the Newton contact-force collision term and the obstacle meshes it collides with.
- ``collision``: the sum of collision terms; ``rejection``: the penalty on rejected directions.
"""
