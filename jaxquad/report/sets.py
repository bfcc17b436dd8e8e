"""Gain sets of ``jaxquad report``: several gain sets of one controller compared side by
side on the same seeds (``[[sets]]`` in a report TOML, repeated ``--gains`` on the command
line), the first the baseline of the paired differences.

A set is a label (it names files: ``worst_<label>.png``, ``seeds_<label>.csv``) and gains
over the base: a tuner ``gains.toml`` with the controller's table, inline gains, or none
(the base's, ``--gains table2``). :func:`resolve_sets` checks them and writes each set's
full gains inline (what the resolved ``config.toml`` holds, so it reruns without the
files); :func:`entries` lists what a report compares (the sets, or else the controllers);
:func:`gain_sets_from_flags` reads ``--gains table2 | LABEL=PATH | PATH`` with one-line
errors naming the flag.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, NamedTuple

from pydantic import Field

from jaxquad.config import parse_config, read_toml
from jaxquad.config.schema import Config, ConfigError
from jaxquad.config.sections import Strict, merge
from jaxquad.control import registry

__all__ = [
    "LABEL", "Entry", "GainSet", "entries", "gain_sets_from_flags", "is_comparison",
    "resolve_sets", "base_dump", "check_gains_file",
]  # fmt: skip

#: a gain set's label: it names files (``worst_<label>.png``, ``seeds_<label>.csv``)
LABEL = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$"
_LABEL_RULE = "letters, digits, '_', '.', '-', up to 40, starting with a letter or digit"


class GainSet(Strict):
    """``[[sets]]``: one gain set of the report's controller. ``gains``: a tuner
    ``gains.toml`` (relative to the config file) with the controller's table (and the
    ``[design]`` the gains were tuned with, if any); ``ptcm`` / ``cmtc``: inline gains,
    merged over the file's; neither: the base gains; ``design``: ``[design]`` fields over
    the file's and the base's. The resolved config holds every set's full gains inline (no
    file), and its full design where it is not the base's."""

    label: Annotated[str, Field(pattern=LABEL)]
    gains: str | None = None
    ptcm: dict | None = None
    cmtc: dict | None = None
    design: dict | None = None


def base_dump(base_cfg: Config) -> dict:
    """The base as a validated simulate mapping, without ``[sim]``."""
    base = parse_config(base_cfg.model_dump()).model_dump(exclude_none=True)
    base.pop("sim")
    return base


def _set_config(base_cfg: Config, name: str, gains: dict, design: dict | None = None) -> Config:
    cfg = parse_config(merge(base_dump(base_cfg), {name: gains, "design": design or {}}))
    cfg.sim.dtype = base_cfg.sim.dtype
    return cfg


def resolve_sets(cfg, base_cfg: Config, root: Path | None) -> None:
    """Check ``[[sets]]`` and replace each set's file and inline gains by its full gains
    inline (what the resolved config holds)."""
    if not cfg.sets:
        return
    if len(cfg.controllers) != 1:
        _fail("sets", f"gain sets compare one controller, controllers has {len(cfg.controllers)}")
    name = cfg.controllers[0]
    seen = set()
    for i, s in enumerate(cfg.sets):
        if s.label in seen:
            _fail(f"sets[{i}].label", f"repeated label '{s.label}'")
        seen.add(s.label)
        other = next((c for c in registry.CONTROLLERS if c != name and getattr(s, c)), None)
        if other:
            _fail(f"sets[{i}].{other}", f"the sets compare {name}: no [{other}] gains here")
        gains, design = {}, {}
        if s.gains is not None:
            path = Path(s.gains) if root is None or Path(s.gains).is_absolute() else root / s.gains
            frag = read_toml(path, f"sets[{i}].gains file")
            gains = _gains_table(frag, name, f"sets[{i}].gains")
            design = frag.get("design", {})
        gains = merge(gains, getattr(s, name) or {})
        design = merge(design, s.design or {})
        try:
            full = _set_config(base_cfg, name, gains, design)
        except ConfigError as err:
            raise ConfigError(f"config field 'sets[{i}]' ('{s.label}'): {err}") from None
        s.gains = None
        setattr(s, name, getattr(full, name).model_dump(exclude_none=True))
        own = full.design.model_dump()
        s.design = None if own == base_cfg.design.model_dump() else own


def check_gains_file(frag: dict, what: str) -> None:
    """A tuner gains.toml has [ptcm] / [cmtc] tables and at most a [design] table."""
    extra = set(frag) - {*registry.CONTROLLERS, "design"}
    if extra:
        raise ConfigError(f"{what}: a tuner gains.toml has only [ptcm] / [cmtc] tables and "
                          f"[design], got {sorted(extra)}")  # fmt: skip


def _gains_table(frag: dict, name: str, what: str) -> dict:
    """The ``[name]`` table of a tuner gains.toml ``frag`` (:func:`check_gains_file`)."""
    check_gains_file(frag, what)
    if name not in frag:
        got = f"only [{'], ['.join(sorted(frag))}]" if frag else "no table"
        raise ConfigError(f"{what}: no [{name}] table ({got}): not a gains file of {name}")
    return frag[name]


class Entry(NamedTuple):
    """One compared column of the report: a label, its controller and its simulate config
    (the base, with the set's gains)."""

    label: str
    controller: str
    config: Config


def entries(cfg, base_cfg: Config) -> list[Entry]:
    """What the report compares, in page order (the first is the baseline of the paired
    differences): the gain sets of the one controller, or else the controllers."""
    if not cfg.sets:
        return [Entry(c, c, base_cfg) for c in cfg.controllers]
    name = cfg.controllers[0]
    return [
        Entry(s.label, name, _set_config(base_cfg, name, getattr(s, name), s.design))
        for s in cfg.sets
    ]


def _flag_label(spec: str) -> tuple[str, str | None]:
    """``table2``, ``LABEL=PATH`` or a bare ``PATH`` (label: the file's stem, or its
    folder's name for a ``gains.toml``) -> (label, path or None)."""
    if spec == "table2":
        return "table2", None
    if "=" in spec:
        label, path = spec.split("=", 1)
        if not re.fullmatch(LABEL, label):
            raise ConfigError(
                f"--gains '{spec}': label '{label}' must be {_LABEL_RULE} (LABEL=PATH)"
            )
        if label == "table2":
            raise ConfigError(f"--gains '{spec}': the label 'table2' names the base gains "
                              "(--gains table2); give this file another label")  # fmt: skip
        if not path:
            raise ConfigError(f"--gains '{spec}': no file after '=' (LABEL=PATH)")
        return label, path
    p = Path(spec)
    label = p.parent.resolve().name if p.stem == "gains" else p.stem
    if not re.fullmatch(LABEL, label):
        raise ConfigError(f"--gains '{spec}': the label '{label}' taken from the path is not "
                          f"{_LABEL_RULE}: give one, LABEL=PATH")  # fmt: skip
    return label, spec


def gain_sets_from_flags(specs: list[str], name: str) -> list[dict]:
    """The ``--gains`` flags of a comparison (``table2``, ``LABEL=PATH``, ``PATH``) as the
    ``[[sets]]`` of controller ``name``, each file read and checked (one-line errors naming
    the flag)."""
    sets, seen = [], {}
    for spec in specs:
        label, path = _flag_label(spec)
        if label in seen:
            raise ConfigError(f"--gains '{spec}': label '{label}' already names --gains "
                              f"'{seen[label]}' (LABEL=PATH gives another)")  # fmt: skip
        seen[label] = spec
        if path is None:
            sets.append({"label": label})
            continue
        frag = read_toml(path, f"--gains '{label}' file")
        table = _gains_table(frag, name, f"--gains '{spec}'")
        design = frag.get("design")
        try:
            parse_config({name: table, "design": design or {}})
        except ConfigError as err:
            raise ConfigError(f"--gains '{spec}': {err}") from None
        sets.append({"label": label, name: table, **({"design": design} if design else {})})
    return sets


def is_comparison(gains) -> bool:
    """Several ``--gains``, or one ``LABEL=PATH`` or ``table2``: gain sets, not the base."""
    specs = [gains] if isinstance(gains, str) else list(gains or [])
    return len(specs) > 1 or any(s == "table2" or "=" in s for s in specs)


def _fail(field: str, msg: str):
    raise ConfigError(f"config field '{field}': {msg}")
