"""The optimiser: MPPI (``mppi``) and its Halton + cubic B-spline sampler (``sampling``).

MPPI takes its sampler, rollout (``planner.dynamics``) and cost (``planner.costs``) injected.
"""
