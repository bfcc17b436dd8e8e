"""The ``jaxquad`` command line (:mod:`~jaxquad.cli.main`)."""

from jaxquad.cli.env import CPU_FLAGS
from jaxquad.cli.main import build_parser, main

__all__ = ["CPU_FLAGS", "build_parser", "main"]
