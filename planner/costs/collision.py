"""The sum of collision terms (risk + contact), itself a ``ContactCost``."""

from __future__ import annotations

import torch

from planner.costs.terms import ContactCost

__all__ = ["CollisionSum"]


class CollisionSum:
    """The sum of collision terms (e.g. RiskContourCost + NewtonContactCost), a ``ContactCost``;
    each term keeps its own units, so PlannerCost's alpha_c weighs both as it weighs either alone."""

    name = "both"

    def __init__(self, *terms: ContactCost):
        if not terms:
            raise ValueError("CollisionSum needs at least one term")
        self.terms = terms

    def __call__(self, states: torch.Tensor) -> torch.Tensor:
        """Sum over the terms of term(states), (N, H)."""
        total = self.terms[0](states)
        for term in self.terms[1:]:
            total = total + term(states)
        return total

    def grow_if_overflowed(self, limit: int = 256) -> bool:
        """Every term's ``grow_if_overflowed``, where it has one; whether any grew."""
        grown = [term.grow_if_overflowed(limit) for term in self.terms if hasattr(term, "grow_if_overflowed")]
        return any(grown)
