"""``jaxquad merge DIR... --out DIR``: the shards of one sweep -> the outputs of an unsharded
run, bit for bit (the same chunk files, assembled by the same code).

Every DIR must hold the same resolved ``config.toml`` (one sweep); a chunk found in two
DIRs must be byte-identical; every chunk of the sweep must be present. Errors are
:class:`jaxquad.ConfigError` (exit 2), raised before anything is written.
"""

from __future__ import annotations

from pathlib import Path

from jaxquad.config.schema import ConfigError
from jaxquad.jobs.chunks import chunk_path
from jaxquad.jobs.files import atomic_write
from jaxquad.jobs.outdir import check_job, prepare_job
from jaxquad.jobs.record import fingerprint
from jaxquad.sweep import outputs
from jaxquad.sweep.api import OWNED
from jaxquad.sweep.run import plan
from jaxquad.sweep.space import points

__all__ = ["merge"]


def merge(dirs: list[Path], out: Path, force: bool = False) -> list[str]:
    from jaxquad.sweep.config import load_sweep_config

    texts = {}
    for d in dirs:
        f = d / "config.toml"
        if not f.is_file():
            raise ConfigError(f"merge: no config.toml in '{d}' (not a sweep directory)")
        texts[d] = f.read_text()
    text = texts[dirs[0]]
    for d, t in texts.items():
        if t != text:
            raise ConfigError(f"merge: '{d}' is a different sweep from '{dirs[0]}'")
    cfg, _ = load_sweep_config(dirs[0] / "config.toml")
    space = points(cfg)
    p = plan(cfg, len(space.values))
    if p.chunk != cfg.chunk:
        raise ConfigError(f"merge: '{dirs[0]}/config.toml' has chunk {cfg.chunk} != {p.chunk}")
    found: dict[int, Path] = {}
    for d in dirs:
        for c in range(p.n_chunks):
            f = chunk_path(d, c)
            if not f.exists():
                continue
            if c in found and found[c].read_bytes() != f.read_bytes():
                raise ConfigError(f"merge: chunk {c} differs between '{found[c]}' and '{f}'")
            found.setdefault(c, f)
    missing = [c for c in range(p.n_chunks) if c not in found]
    if missing:
        head = ", ".join(map(str, missing[:8])) + (", ..." if len(missing) > 8 else "")
        raise ConfigError(f"merge: {len(missing)} of {p.n_chunks} chunks missing ({head})")
    if any(out.resolve() == d.resolve() for d in dirs):
        raise ConfigError(f"merge: --out '{out}' is one of the inputs")
    check_job(out, text, resume=False, force=force, what="sweep")
    prepare_job(out, text, force, OWNED)
    for c, f in sorted(found.items()):
        dst = chunk_path(out, c)
        atomic_write(dst, Path(f).read_bytes())
    extra = dict(merged_from=[str(d) for d in dirs], fingerprint=fingerprint(text))
    return outputs.finish(out, cfg, space, p, list(found), extra)
