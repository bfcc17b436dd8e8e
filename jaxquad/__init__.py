"""jaxquad: a JAX-vectorised batch simulator for the IT2 adaptive fuzzy sliding-mode quadrotor
controller of Nafia et al. (2018)."""

__version__ = "0.1.0"
