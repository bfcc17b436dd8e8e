"""``report.html``: one self-contained page (inline CSS, PNGs as base64 data URIs, no script,
no external resource), rendered by plain string templating from the ``report.json`` dict,
so every number of a table cell is the one in the JSON (formatted by :func:`fmt`)."""

from __future__ import annotations

import base64
import html as _html
import json

from jaxquad.report.build import METRICS, unit
from jaxquad.stats import QUANTILES

__all__ = ["fmt", "render"]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1180px;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0;font-size:.86em}
th,td{border:1px solid #ddd;padding:.25em .5em;text-align:right;vertical-align:top}
th{background:#f3f3f3}td.l,th.l{text-align:left}.ci{color:#777;font-size:.85em}
img{max-width:100%;border:1px solid #eee}figure{margin:1em 0}figcaption{font-size:.9em;color:#444}
pre{background:#f7f7f7;padding:.8em;overflow-x:auto;font-size:.8em}.bad{color:#b00}
"""


def fmt(x) -> str:
    """The one spelling of a number in the page: 4 significant digits, ``-`` for none."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return f"{x:.4g}"


def _e(text) -> str:
    return _html.escape(str(text))


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{_e(alt)}">'


def _table(head: list[str], rows: list[list[str]], left: int = 1) -> str:
    th = "".join(
        f'<th class="l">{h}</th>' if i < left else f"<th>{h}</th>" for i, h in enumerate(head)
    )
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="l">{c}</td>' if i < left else f"<td>{c}</td>" for i, c in enumerate(r)
        )
        + "</tr>"
        for r in rows
    )
    return f"<table><tr>{th}</tr>{body}</table>"


def _cell(d: dict, stat: str) -> str:
    ci = (d.get("ci") or {}).get(stat)
    inner = f'<br><span class="ci">[{fmt(ci[0])}, {fmt(ci[1])}]</span>' if ci else ""
    return fmt(d[stat]) + inner


def _divergence(report: dict) -> str:
    rows = []
    for name, c in report["controllers"].items():
        d = c["divergence"]
        rows.append(
            [
                name.upper(),
                fmt(d["n"]),
                fmt(d["diverged"]),
                fmt(d["rate"]),
                f"[{fmt(d['ci'][0])}, {fmt(d['ci'][1])}]",
                fmt(d["t_first"]),
                fmt(d["t_median"]),
            ]
        )
    level = report["statistics"]["ci"]
    head = [
        "controller",
        "seeds",
        "diverged",
        "rate",
        f"Wilson {fmt(level * 100)} %",
        "first t (s)",
        "median t (s)",
    ]
    return _table(head, rows)


def _summary(name: str, window: str, stats: dict, level: float) -> str:
    head = [
        "metric",
        "unit",
        "n",
        "mean",
        *[k.upper() if k != "median" else "median" for k in QUANTILES],
        "worst",
    ]
    rows = []
    for metric, labels, desc in METRICS:
        for lab in labels:
            col = f"{metric}_{lab}@{window}" if lab is not None else f"{metric}@{window}"
            d = stats[col]
            what = f"{desc}" + (f" <b>{_e(lab)}</b>" if lab is not None else "")
            rows.append(
                [
                    what,
                    _e(unit(metric, lab)),
                    fmt(d["n"]),
                    *[_cell(d, s) for s in ("mean", *QUANTILES)],
                    fmt(d["worst"]),
                ]
            )
    cap = (
        f"<p><b>{name.upper()}</b>, window [{window.replace('-', ', ')}] s; over the healthy "
        f"seeds; bootstrap {fmt(level * 100)} % intervals in brackets.</p>"
    )
    return cap + _table(head, rows, left=2)


def _gains(report: dict) -> str:
    out = []
    axes = ["z", "phi", "theta", "psi", "x", "y"]
    for name, g in report["gains"].items():
        rows = [[_e(f), *[fmt(v) for v in vals]] for f, vals in g.items()]
        out.append(f"<p><b>{name.upper()}</b></p>" + _table(["gain", *axes], rows))
    return "".join(out)


def _kv(d: dict) -> str:
    rows = [
        [
            _e(k),
            _e(json.dumps(v))
            if isinstance(v, list | dict)
            else _e(fmt(v) if isinstance(v, float) else v),
        ]
        for k, v in d.items()
    ]
    return _table(["field", "value"], rows)


def render(report: dict, images: dict[str, tuple[bytes, str]]) -> str:
    """The page; ``images[name] = (png bytes, caption)`` in display order."""
    sc, seeds = report["scenario"], report["seeds"]
    level = report["statistics"]["ci"]
    parts = [f"<h1>{_e(report['title'])}</h1>"]
    sw, last = report["software"], seeds["start"] + seeds["count"] - 1
    parts.append(
        f"<p>{fmt(seeds['count'])} seeds ({fmt(seeds['start'])} .. {fmt(last)}) of the "
        f"disturbance family, {fmt(sc['duration'])} s at dt = {fmt(sc['dt'])} s "
        f"({fmt(sc['steps'])} steps), {_e(report['dtype'])}, on {_e(sw['platform'])} "
        f"({_e(sw['device'])}). Windows: {', '.join(_e(w) for w in sc['windows'])} s. "
        f"{_e(sc['windows_note'])}</p>"
    )
    parts.append("<h2>Divergence</h2>" + _divergence(report))
    parts.append("<h2>Summary</h2>")
    for name, c in report["controllers"].items():
        for window, stats in c["windows"].items():
            parts.append(_summary(name, window, stats, level))
    parts.append("<h2>Figures</h2>")
    for key, (png, caption) in images.items():
        parts.append(f"<figure>{_img(png, key)}<figcaption>{_e(caption)}</figcaption></figure>")
    parts.append("<h2>Worst seeds</h2>")
    rows = [
        [name.upper(), fmt(w["seed"]), fmt(w["rmse_pos"]), fmt(w["diverged"]), fmt(w["t_diverged"])]
        for name, c in report["controllers"].items()
        for w in c["worst"]
    ]
    parts.append(
        _table(
            [
                "controller",
                "seed",
                f"position RMS [{_e(sc['windows'][-1])}] (m)",
                "diverged",
                "t (s)",
            ],
            rows,
        )
    )
    parts.append("<h2>Reproduce</h2>")
    parts.append(
        f"<p>Rerun with <code>{_e(report['reproduce']['command'])}</code>, the resolved "
        "configuration below (also <code>config.toml</code> next to this page): scenario, "
        "family, gains, seeds, dtype. Seed k draws <code>jax.random.key(k)</code>; a seed's "
        "numbers do not depend on the chunk it ran in.</p>"
    )
    parts.append("<h3>Gains</h3>" + _gains(report))
    parts.append("<h3>Disturbance family</h3>" + _kv(sc["family"]))
    parts.append("<h3>Plant and reference</h3>" + _kv(sc["plant"]) + _kv(sc["reference"]))
    parts.append("<h3>Software and device</h3>" + _kv(report["software"]))
    parts.append("<h3>Run</h3>" + _kv(report["run"]))
    parts.append(f"<h3>config.toml</h3><pre>{_e(report['reproduce']['config_toml'])}</pre>")
    body = "\n".join(parts)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(report['title'])}</title><style>{_CSS}</style></head>\n<body>\n{body}\n</body></html>\n"
    )
