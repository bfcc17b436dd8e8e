"""Numerical building blocks of the lanes layout: float32 polynomial sin/cos
(:mod:`~jaxquad.numerics.fastmath`), short-axis sums as add chains
(:mod:`~jaxquad.numerics.unrolled`), compensated accumulation
(:mod:`~jaxquad.numerics.compensated`), fusion boundaries (:mod:`~jaxquad.numerics.fusion`)."""
