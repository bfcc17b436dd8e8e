"""Controller registry: a name -> a builder of ``(controller, params)`` from a :class:`Config`.

The CLI, the bench, :func:`jaxquad.make` and what sits on them (tuner, sweeps, reports) look
controllers up here, so adding a controller is one entry.
"""

from __future__ import annotations

from collections.abc import Callable

from jaxquad.control.cmtc import CMTCParams, cmtc
from jaxquad.control.params import CMTCGains, PTCMGains
from jaxquad.control.ptcm import PTCMParams, ptcm

__all__ = ["CONTROLLERS", "GAINS", "build", "register"]


def _ptcm(cfg):
    c = cfg.ptcm
    return ptcm(c.type_reduction, c.g_floor), PTCMParams(cfg.ptcm_gains(), cfg.design_tree())


def _cmtc(cfg):
    c = cfg.cmtc
    params = CMTCParams(cfg.cmtc_gains(), cfg.design_tree(gravity_prior=c.gravity_prior))
    return cmtc(c.st_form, c.g_floor), params


_BUILDERS: dict[str, Callable] = {"ptcm": _ptcm, "cmtc": _cmtc}
#: the registered controller names, in registration order
CONTROLLERS: tuple[str, ...] = tuple(_BUILDERS)
#: each controller's gains NamedTuple (its fields are what a tuner or a sweep may set)
GAINS: dict[str, type] = {"ptcm": PTCMGains, "cmtc": CMTCGains}


def register(name: str, builder: Callable, gains: type) -> None:
    """Add ``builder(cfg) -> (controller, params)`` under ``name``, ``gains`` the
    NamedTuple of its ``params.gains``."""
    global CONTROLLERS
    _BUILDERS[name] = builder
    GAINS[name] = gains
    CONTROLLERS = tuple(_BUILDERS)


def build(name: str, cfg):
    """``(controller, params)`` of controller ``name`` configured by ``cfg``."""
    if name not in _BUILDERS:
        raise ValueError(f"controller must be one of {tuple(_BUILDERS)}, got {name!r}")
    return _BUILDERS[name](cfg)
