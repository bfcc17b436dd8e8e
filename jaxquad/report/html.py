"""``report.html``: one self-contained page (inline CSS, PNGs as base64 data URIs, no script,
no external resource), rendered by plain string templating from the ``report.json`` dict,
so every number of a table cell is the one in the JSON (formatted by :func:`fmt`).

The page leads with its answer: the summary (per compared set, over the last window: the
divergence rate, the 3-D position RMS mean / P95 / worst, the mean chattering of u2 and
u3, each with its interval, and for every set after the first a row of paired
differences to the first, with the per-seed win rate), then the ECDF of the position
RMS; then every figure; then the full tables, each in a ``<details>`` block (HTML alone
folds them: no script)."""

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
tr.d td{background:#f6f9ff}.good{color:#060}.worse{color:#b00}
details{margin:.5em 0;border:1px solid #e4e4e4;padding:.3em .7em}
summary{cursor:pointer;font-weight:600}.lead{font-size:1.02em}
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


def _pct(x) -> str:
    return "-" if x is None else f"{fmt(x)} %"


def _delta(c: dict, stat: str) -> str:
    """A paired difference: the difference, its interval and the relative change."""
    if not c["n"]:
        return "-"
    d = c["diff"][stat]
    ci = (c.get("ci") or {}).get(stat)
    # coloured where the interval excludes 0: green lower (better), red higher
    sure = ci is not None and None not in ci
    cls = ("good" if ci[1] < 0 else "worse" if ci[0] > 0 else "") if sure else ""
    out = f'<span class="{cls}">{fmt(d)}</span>' if cls else fmt(d)
    if ci:
        out += f'<br><span class="ci">[{fmt(ci[0])}, {fmt(ci[1])}]</span>'
    return out + f'<br><span class="ci">{_pct(c["rel_pct"][stat])}</span>'


def _win(c: dict) -> str:
    w = c.get("win")
    if not w:
        return "-"
    ci = w.get("ci")
    inner = f'<br><span class="ci">[{fmt(ci[0])}, {fmt(ci[1])}]</span>' if ci else ""
    counts = f"{fmt(w['wins'])} / {fmt(w['ties'])} / {fmt(w['losses'])}"
    return fmt(w["rate"]) + inner + f'<br><span class="ci">{counts}</span>'


def _rate(d: dict) -> str:
    return (f"{fmt(d['diverged'])} / {fmt(d['n'])} = {fmt(d['rate'])}"
            f'<br><span class="ci">[{fmt(d["ci"][0])}, {fmt(d["ci"][1])}]</span>')  # fmt: skip


def _rate_delta(c: dict, base: str, label: str) -> str:
    d = c["divergence"]
    return (f"{fmt(d['diff'])}"
            f'<br><span class="ci">[{fmt(d["ci"][0])}, {fmt(d["ci"][1])}]</span>'
            f'<br><span class="ci">both {fmt(d["both"])}, only {_e(base)} {fmt(d["only_a"])}, '
            f"only {_e(label)} {fmt(d['only_b'])}, neither {fmt(d['neither'])}</span>")  # fmt: skip


def _headline(report: dict) -> str:
    """The summary block: one row per set, one row of paired differences per later set."""
    head = report["headline"]
    w = head["window"]
    sets, comp = report["sets"], report["compare"]
    labels = list(sets)
    base = labels[0]
    cols = [(r["column"], st) for r in head["rows"] for st in r["stats"]]
    names = {"rmse_pos": "position RMS", "chattering_u2": "chattering u2",
             "chattering_u3": "chattering u3"}  # fmt: skip
    th = ["set", "controller", f"diverged (Wilson {fmt(100 * report['statistics']['ci'])} %)"]
    for col, st in cols:
        metric, lab = col.split("@")[0].split("_", 1)
        th.append(f"{names.get(col.split('@')[0], metric)} {st} ({_e(unit(metric, lab))})")
    if comp:
        th.append(f"seeds lower than {_e(base)}: win rate (wins / ties / losses)")
    rows = []
    for lab in labels:
        s = sets[lab]
        stats_ = s["windows"][w]
        row = [f"<b>{_e(lab)}</b>", _e(s["controller"].upper()), _rate(s["divergence"])]
        row += [_cell(stats_[col], st) if st != "worst" else fmt(stats_[col][st])
                for col, st in cols]  # fmt: skip
        if comp:
            row.append("baseline" if lab == base else "")
        rows.append(("", row))
        if lab in comp:
            c = comp[lab]
            cw = c["windows"][w]
            row = [f"&Delta; {_e(lab)} &minus; {_e(base)}", f"{fmt(c['n_common'])} paired seeds",
                   _rate_delta(c, base, lab)]  # fmt: skip
            row += [_delta(cw[col], st) for col, st in cols]
            row.append(_win(cw[cols[0][0]]))
            rows.append((' class="d"', row))
    ths = "".join(f'<th class="l">{h}</th>' if i < 2 else f"<th>{h}</th>" for i, h in enumerate(th))
    body = "".join(
        f"<tr{cls}>"
        + "".join(f'<td class="l">{c}</td>' if i < 2 else f"<td>{c}</td>" for i, c in enumerate(r))
        + "</tr>"
        for cls, r in rows
    )
    level = fmt(100 * report["statistics"]["ci"])
    note = (
        f'<p class="lead">Window [{_e(w.replace("-", ", "))}] s, over the healthy seeds; '
        f"bootstrap {level} % intervals in brackets. "
        + (
            f"&Delta; rows: the paired difference to <b>{_e(base)}</b> on the same seeds "
            "(those healthy in both; negative = lower = better), its paired bootstrap interval "
            "(green: lower, red: higher, where it excludes 0) and the relative change; the "
            "divergence difference with Newcombe's paired interval. Win rate: the share of "
            "seeds whose position RMS is lower than "
            f"{_e(base)}'s (ties half).</p>"
            if comp
            else "</p>"
        )
    )
    return note + f"<table><tr>{ths}</tr>{body}</table>"


def _full(report: dict, window: str) -> str:
    """Every summary row of one window, the sets side by side (a row each) and the paired
    differences to the first set."""
    sets, comp = report["sets"], report["compare"]
    labels = list(sets)
    base = labels[0]
    stat_names = ["mean", *QUANTILES]
    head = ["metric", "unit", "set", "n", *[k.upper() if k != "median" else "median"
                                            for k in stat_names], "worst"]  # fmt: skip
    if comp:
        head.append(f"win rate vs {_e(base)}")
    rows = []
    for metric, labs, desc in METRICS:
        for lab in labs:
            col = f"{metric}_{lab}@{window}" if lab is not None else f"{metric}@{window}"
            what = f"{desc}" + (f" <b>{_e(lab)}</b>" if lab is not None else "")
            for i, name in enumerate(labels):
                d = sets[name]["windows"][window][col]
                row = [what if i == 0 else "", _e(unit(metric, lab)) if i == 0 else "",
                       _e(name), fmt(d["n"]), *[_cell(d, st) for st in stat_names],
                       fmt(d["worst"])]  # fmt: skip
                if comp:
                    row.append("")
                rows.append(("", row))
                if name in comp:
                    c = comp[name]["windows"][window][col]
                    row = ["", "", f"&Delta; {_e(name)} &minus; {_e(base)}", fmt(c["n"]),
                           *[_delta(c, st) for st in stat_names], _delta_worst(c),
                           _win(c)]  # fmt: skip
                    rows.append((' class="d"', row))
    th = "".join(
        f'<th class="l">{h}</th>' if i < 3 else f"<th>{h}</th>" for i, h in enumerate(head)
    )
    body = "".join(
        f"<tr{cls}>"
        + "".join(f'<td class="l">{c}</td>' if i < 3 else f"<td>{c}</td>" for i, c in enumerate(r))
        + "</tr>"
        for cls, r in rows
    )
    return f"<table><tr>{th}</tr>{body}</table>"


def _delta_worst(c: dict) -> str:
    if not c["n"]:
        return "-"
    return fmt(c["diff"]["worst"]) + f'<br><span class="ci">{_pct(c["rel_pct"]["worst"])}</span>'


def _divergence(report: dict) -> str:
    rows = []
    comp = report["compare"]
    labels = list(report["sets"])
    for name, c in report["sets"].items():
        d = c["divergence"]
        rows.append(
            [
                _e(name),
                _e(c["controller"].upper()),
                fmt(d["n"]),
                fmt(d["diverged"]),
                fmt(d["rate"]),
                f"[{fmt(d['ci'][0])}, {fmt(d['ci'][1])}]",
                fmt(d["t_first"]),
                fmt(d["t_median"]),
            ]
        )
        if name in comp:
            x = comp[name]["divergence"]
            rows.append(
                [
                    f"&Delta; {_e(name)} &minus; {_e(labels[0])}",
                    f"both {fmt(x['both'])}, only {_e(labels[0])} {fmt(x['only_a'])}, only "
                    f"{_e(name)} {fmt(x['only_b'])}, neither {fmt(x['neither'])}",
                    fmt(x["n"]), "", fmt(x["diff"]),
                    f"[{fmt(x['ci'][0])}, {fmt(x['ci'][1])}] (Newcombe)", "", "",
                ]
            )  # fmt: skip
    level = report["statistics"]["ci"]
    head = ["set", "controller", "seeds", "diverged", "rate", f"Wilson {fmt(level * 100)} %",
            "first t (s)", "median t (s)"]  # fmt: skip
    return _table(head, rows, left=2)


def _gains(report: dict) -> str:
    """The gains of every set side by side: a row per gain and set."""
    axes = ["z", "phi", "theta", "psi", "x", "y"]
    by_ctrl: dict[str, list[str]] = {}
    for name, s in report["sets"].items():
        by_ctrl.setdefault(s["controller"], []).append(name)
    out = []
    for ctrl, names in by_ctrl.items():
        fields = list(report["gains"][names[0]])
        rows = [
            [_e(f) if i == 0 else "", _e(n), *[fmt(v) for v in report["gains"][n][f]]]
            for f in fields
            for i, n in enumerate(names)
        ]
        out.append(f"<p><b>{_e(ctrl.upper())}</b></p>" + _table(["gain", "set", *axes], rows, 2))
    return "".join(out)


def _design_diff(report: dict) -> tuple[list[str], dict[str, list]]:
    """The sets with a ``[design]`` record, in page order, and the fields whose value is not
    the same for every one of them: field -> values in that order (empty: one design)."""
    designs = report.get("design", {})
    labels = [lab for lab in report["sets"] if lab in designs]
    if not labels:
        return labels, {}
    first = designs[labels[0]]
    return labels, {
        f: [designs[lab][f] for lab in labels]
        for f in first
        if any(designs[lab][f] != first[f] for lab in labels[1:])
    }


def _design_note(report: dict) -> str:
    """One line under the intro when the sets fly different designs: a tuned set keeps the
    ``[design]`` it was tuned with, so its column is not its gains alone."""
    labels, diff = _design_diff(report)
    if not diff:
        return ""
    parts = [
        f"<code>{_e(f)}</code> "
        + ", ".join(f"{_e(lab)} {_e(_val(v))}" for lab, v in zip(labels, vals, strict=True))
        for f, vals in diff.items()
    ]
    return (
        "<p><b>The sets fly different designs</b> (<code>[design]</code>; a tuned gains file "
        f"brings the design it was tuned with): {'; '.join(parts)}.</p>"
    )


def _val(v) -> str:
    return (
        json.dumps(v) if isinstance(v, list | dict) else fmt(v) if isinstance(v, float) else str(v)
    )


def _designs(report: dict) -> str:
    """Every set's ``[design]`` side by side: a row per field, the fields that differ first."""
    labels, diff = _design_diff(report)
    if not labels:
        return ""
    designs = report["design"]
    fields = [*diff, *(f for f in designs[labels[0]] if f not in diff)]
    rows = [[_e(f) + (" (differs)" if f in diff else ""),
             *[_e(_val(designs[lab][f])) for lab in labels]] for f in fields]  # fmt: skip
    return "<p><b>Design</b> (<code>[design]</code>)</p>" + _table(
        ["field", *map(_e, labels)], rows
    )


def _kv(d: dict) -> str:
    return _table(["field", "value"], [[_e(k), _e(_val(v))] for k, v in d.items()])


def _details(title: str, body: str) -> str:
    return f"<details><summary>{title}</summary>{body}</details>"


def _figure(key: str, png: bytes, caption: str) -> str:
    return f"<figure>{_img(png, key)}<figcaption>{_e(caption)}</figcaption></figure>"


def _missions(report: dict, images: dict) -> str:
    """One section per mission: its reference table, the summary block of the sets flying it
    (:func:`_headline`, the same seeds) and its ECDF."""
    out = ["<h2>Missions</h2><p>The same seeds, gain sets and horizon on each mission below "
           "(the summary above flies the base's reference).</p>"]  # fmt: skip
    for label, m in report["missions"].items():
        ref = ", ".join(f"{_e(k)} = {_e(json.dumps(v))}" for k, v in m["reference"].items())
        out.append(f"<h3>Mission {_e(label)}</h3><p><code>[reference]</code> {ref}</p>")
        out.append(_headline({**report, "sets": m["sets"], "compare": m["compare"]}))
        if f"mission_{label}" in images:
            out.append(_figure(f"mission_{label}", *images[f"mission_{label}"]))
    return "".join(out)


def render(report: dict, images: dict[str, tuple[bytes, str]]) -> str:
    """The page; ``images[name] = (png bytes, caption)`` in display order (``ecdf_position``
    goes into the summary)."""
    sc, seeds = report["scenario"], report["seeds"]
    level = report["statistics"]["ci"]
    parts = [f"<h1>{_e(report['title'])}</h1>"]
    sw, last = report["software"], seeds["start"] + seeds["count"] - 1
    labels = list(report["sets"])
    parts.append(
        f"<p>{fmt(seeds['count'])} seeds ({fmt(seeds['start'])} .. {fmt(last)}) of the "
        f"disturbance family, the same for every set ({', '.join(_e(x) for x in labels)}), "
        f"{fmt(sc['duration'])} s at dt = {fmt(sc['dt'])} s "
        f"({fmt(sc['steps'])} steps), {_e(report['dtype'])}, on {_e(sw['platform'])} "
        f"({_e(sw['device'])}). Windows: {', '.join(_e(w) for w in sc['windows'])} s. "
        f"{_e(sc['windows_note'])}</p>"
    )
    parts.append(_design_note(report))
    parts.append("<h2>Summary</h2>" + _headline(report))
    if "ecdf_position" in images:
        parts.append(_figure("ecdf_position", *images["ecdf_position"]))
    missions = report.get("missions", {})
    if missions:
        parts.append(_missions(report, images))
    parts.append("<h2>Figures</h2>")
    for key, (png, caption) in images.items():
        if key != "ecdf_position" and key.removeprefix("mission_") not in missions:
            parts.append(_figure(key, png, caption))
    parts.append("<h2>Tables</h2>")
    parts.append(
        "<p>Per-seed values of every metric: <code>seeds_&lt;set&gt;.csv</code> and "
        "<code>seeds_&lt;set&gt;.parquet</code> next to this page "
        "(<code>jaxquad.load_results(DIR)</code>).</p>"
    )
    parts.append(_details("Divergence", _divergence(report)))
    for window in sc["windows"]:
        title = f"Every metric, window [{_e(window.replace('-', ', '))}] s"
        cap = (
            f"<p>Over the healthy seeds; bootstrap {fmt(level * 100)} % intervals in brackets"
            + ("; &Delta; rows: paired differences to the first set, relative change below."
               if report["compare"] else ".")
            + "</p>"
        )  # fmt: skip
        parts.append(_details(title, cap + _full(report, window)))
    rows = [
        [_e(name), fmt(w["seed"]), fmt(w["rmse_pos"]), fmt(w["diverged"]), fmt(w["t_diverged"])]
        for name, c in report["sets"].items()
        for w in c["worst"]
    ]
    head = ["set", "seed", f"position RMS [{_e(sc['windows'][-1])}] (m)", "diverged", "t (s)"]
    parts.append(_details("Worst seeds", _table(head, rows)))
    parts.append(_details("Gains and design", _gains(report) + _designs(report)))
    repro = (
        f"<p>Rerun with <code>{_e(report['reproduce']['command'])}</code>, the resolved "
        "configuration below (also <code>config.toml</code> next to this page): scenario, "
        "family, gains, seeds, dtype. Seed k draws <code>jax.random.key(k)</code>; a seed's "
        "numbers do not depend on the chunk it ran in.</p>"
        + "<h3>Disturbance family</h3>" + _kv(sc["family"])
        + "<h3>Plant and reference</h3>" + _kv(sc["plant"]) + _kv(sc["reference"])
        + "<h3>Software and device</h3>" + _kv(report["software"])
        + "<h3>Run</h3>" + _kv(report["run"])
        + f"<h3>config.toml</h3><pre>{_e(report['reproduce']['config_toml'])}</pre>"
    )  # fmt: skip
    parts.append(_details("Reproduce: scenario, software, run, config.toml", repro))
    body = "\n".join(parts)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(report['title'])}</title><style>{_CSS}</style></head>\n<body>\n{body}\n</body></html>\n"
    )
