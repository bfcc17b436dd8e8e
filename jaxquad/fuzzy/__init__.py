"""Interval type-2 fuzzy engine: membership functions, grid rule bases, type reduction."""

from jaxquad.fuzzy.membership import (
    IT2Gaussian,
    gaussian,
    it2_gaussian,
    it2_gaussian_uncertain_mean,
    it2_gaussian_uncertain_std,
)
from jaxquad.fuzzy.rules import firing_interval, firing_type1, grid_product
from jaxquad.fuzzy.type_reduction import (
    METHODS,
    type_reduce,
    type_reduce_basis,
    weighted_average_basis,
)

__all__ = [
    "IT2Gaussian",
    "METHODS",
    "firing_interval",
    "firing_type1",
    "gaussian",
    "grid_product",
    "it2_gaussian",
    "it2_gaussian_uncertain_mean",
    "it2_gaussian_uncertain_std",
    "type_reduce",
    "type_reduce_basis",
    "weighted_average_basis",
]
