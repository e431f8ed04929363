"""Scenes: USD files -> robot, start, goal, risk tolerance and uncertain polynomial obstacles."""

from .distributions import Distribution, DistributionError, parse_distribution
from .errors import SceneError
from .obstacle import UncertainObstacle, cantelli_bound
from .polynomial import Polynomial, PolynomialSyntaxError, parse_polynomial
from .scene import Scene
from .usd import load, save

__all__ = [
    "Distribution",
    "DistributionError",
    "Polynomial",
    "PolynomialSyntaxError",
    "Scene",
    "SceneError",
    "UncertainObstacle",
    "cantelli_bound",
    "load",
    "parse_distribution",
    "parse_polynomial",
    "save",
]
