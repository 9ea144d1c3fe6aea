"""The evaluation's pages: ``report.html`` (an evaluation in the report's own terms) and
``compare.html`` (two or more evaluations paired episode by episode), self-contained like the
episode pages (docs/viewer.md)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from ._html import STYLE as _STYLE, escape as _e
from .eval.report import INTERVALS_NOTE, LABELS, LEGEND
from .view import write_episode_page

__all__ = ["compare_page", "report_page", "write_compare_page", "write_report_pages"]

_SORT_SCRIPT = """
(function(){
  var table = document.getElementById('episodes');
  if(!table) return;
  var body = table.tBodies[0];
  Array.prototype.forEach.call(table.tHead.rows[0].cells, function(th, col){
    th.addEventListener('click', function(){
      var rows = Array.prototype.slice.call(body.rows);
      var asc = th.getAttribute('data-order') !== 'asc';
      rows.sort(function(a, b){
        var x = a.cells[col].getAttribute('data-v'), y = b.cells[col].getAttribute('data-v');
        var nx = parseFloat(x), ny = parseFloat(y);
        var c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : String(x).localeCompare(String(y));
        return asc ? c : -c;
      });
      rows.forEach(function(r){ body.appendChild(r); });
      th.setAttribute('data-order', asc ? 'asc' : 'desc');
    });
  });
  var only = document.getElementById('errors-only');
  only.addEventListener('change', function(){
    Array.prototype.forEach.call(body.rows, function(r){
      r.style.display = (only.checked && !r.classList.contains('error')) ? 'none' : '';
    });
  });
})();
"""


_NO_PLOTS = "<p class=\"note\">Figures need matplotlib: pip install 'fastsmartway[plots]'.</p>"
"""What a page says in place of its figures without the ``plots`` extra."""


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (the ``plots`` extra), or None without it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def _svg(plt: Any, fig: Any) -> str:
    """``fig`` laid out and drawn as inline SVG (closed afterwards)."""
    import io

    fig.tight_layout()
    buffer = io.StringIO()
    with plt.rc_context({"svg.fonttype": "none"}):  # text as <text>: findable, selectable
        fig.savefig(buffer, format="svg")
    plt.close(fig)
    svg = buffer.getvalue()
    return svg[svg.index("<svg") :]


def _figures(rows: list[Any]) -> str:
    """The report's figures as inline SVG, drawn with matplotlib (the ``plots`` extra), or a
    line saying how to get them. A panel with nothing to count says so in words (a run of a
    baseline reports no tokens and no cost) rather than drawing a bar at zero."""
    plt = _pyplot()
    if plt is None:
        return _NO_PLOTS

    ok = [r for r in rows if r.error is None]
    figures = []
    tokens = [r.total_tokens for r in rows]
    costs = [r.cost_usd for r in rows if r.cost_usd is not None]
    panels: tuple[tuple[str, Any, str], ...] = (
        ("Navigation error (m)", [r.navigation_error for r in ok if r.navigation_error is not None
                                  and r.navigation_error < float("inf")], "nothing to show\n(no finished episode)"),
        ("Steps per episode", [r.steps for r in rows], "no episode"),
        ("Seconds per step", {"perception": [r.perception_s for r in rows],
                              "inference": [r.inference_s for r in rows],
                              "total": [r.step_total_s for r in rows]}, "no episode"),
        ("Tokens per episode", tokens if any(tokens) else [],
         "no tokens\n(no model reported any)"),
        ("Cost per episode ($)", costs if any(costs) else [],
         "no cost\n(no priced model call)"),
    )  # fmt: skip
    for title, data, empty in panels:
        fig, ax = plt.subplots(figsize=(4.2, 2.8))
        if isinstance(data, dict) and rows:
            ax.boxplot(list(data.values()))
            ax.set_xticks(range(1, len(data) + 1), list(data))
        elif data and not isinstance(data, dict):
            ax.hist(data, bins=min(20, max(1, len(set(data)))), color="#2a7ae2")
        else:
            ax.text(0.5, 0.5, empty, ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
        ax.set_title(title)
        figures.append(f'<div class="figure">{_svg(plt, fig)}</div>')
    return f'<div class="views">{"".join(figures)}</div>'


def _inline(markdown: str) -> str:
    """One line of the report's Markdown as HTML: escaped, then ``**bold**`` and ``code``."""
    text = _e(markdown)
    text = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", text)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", text)


def _docs_link() -> str:
    """Where the metrics' definitions are: docs/evaluation.md's "Metrics" table, a link to the
    file when the package runs from a source checkout that has it."""
    doc = Path(__file__).resolve().parents[2] / "docs" / "evaluation.md"
    where = 'docs/evaluation.md, "Metrics"'
    if doc.is_file():
        return f'<a href="{_e(doc.as_uri())}">{_e(where)}</a>'
    return _e(where) + " (in the fastsmartway repository)"


def _metrics(report: Any) -> str:
    """The metrics table in the report's terms, each name linked to its legend entry, and the
    legend: each metric's definition."""
    heads, rows = report.metric_rows()
    body = "".join(
        f'<tr><th><a href="#legend-{_e(name)}">{_e(label)}</a></th>'
        + "".join(f"<td>{_e(c)}</td>" for c in cells)
        + "</tr>"
        for name, label, cells in rows
    )
    table = (
        f'<table id="metrics"><tr><th>metric</th>{"".join(f"<th>{_e(h)}</th>" for h in heads)}'
        f"</tr>{body}</table>"
    )
    legend = "".join(
        f'<dt id="legend-{_e(name)}">{_e(LABELS[name])}</dt><dd>{_inline(LEGEND[name])}</dd>'
        for name, _, _ in rows
    )
    units = (
        "SR, SPL, nDTW, SDTW and OSR x100 (as the paper's Table II prints them), NE and TL in "
        f"metres. {INTERVALS_NOTE}"
    )
    return (
        f'{table}<p class="note">{_e(units)} {_e(report.resolvable() or "")}</p>'
        f'<h3>What each metric is</h3><dl id="legend">{legend}</dl>'
        f'<p class="note">Under VLN-CE\'s rule; the headline rule above sets the thresholds. '
        f"Definitions and sources: {_docs_link()}.</p>"
    )


_KEY_SETTINGS = (
    "mllm", "model", "dataset", "protocol", "dtw", "distance", "config.motion_profile",
    "config.fpbr", "config.fpbr_prediction", "config.disambiguation", "config.max_steps",
    "config.reply_profile", "tagger", "order", "stream", "runs", "seed", "episode_generator",
)  # fmt: skip
"""The settings the page lists first (the rest are in the JSON below them)."""

_SETTINGS_NOTE = (
    "motion_profile: safe clamps every forward motion to the free corridor the depth shows; "
    "paper drives the distance the model answered, as the paper does (docs/evaluation.md, "
    '"Motion profiles"). protocol: the headline success rule (the presets under "Success '
    "presets\"). dtw: exact DTW, or VLN-CE's fastdtw. fpbr_prediction: whether the reply "
    "carries the Prediction the next step reads (the paper's step has none)."
)
"""What the settings a newcomer asks about first mean, in one line each."""


def _settings(report: Any) -> str:
    """The run's settings: the ones that decide a comparison as a table, then all of them
    (report.md's JSON) folded."""
    settings = report.settings
    rows = []
    for key in _KEY_SETTINGS:
        value: Any = settings
        for part in key.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if value is not None:
            rows.append(f"<tr><th>{_e(key)}</th><td>{_e(json.dumps(value, default=str))}</td></tr>")
    everything = report.recorded_settings()
    return (
        f'<table id="settings">{"".join(rows)}</table><p class="note">{_e(_SETTINGS_NOTE)}</p>'
        "<details><summary>All settings (as "
        f"report.md and the results file record them)</summary><pre>"
        f"{_e(json.dumps(everything, indent=2, default=str))}</pre></details>"
    )


def report_page(report: Any, pages: dict[str, str], failed: dict[str, str] | None = None) -> str:
    """The evaluation report as a self-contained page, in report.md's terms: its opening
    sentences (the rule, the motion profile, the runs note), the metrics (x100 where report.md
    prints them so) with a legend, both success rules, the settings, a sortable per-episode
    table (errors filterable) whose rows link to the episode pages (``pages``: a row's trace ->
    the page's path relative to the report), and figures; ``failed``: the traces whose page
    could not be made, and why."""
    unmade = "".join(f"<li>{_e(trace)}: {_e(why)}</li>" for trace, why in (failed or {}).items())
    if unmade:
        unmade = f'<div class="warn">No page for these traces:<ul>{unmade}</ul></div>'
    opening = "".join(f"<p>{_inline(line)}</p>" for line in report.header_lines() if line)
    rules = "".join(
        f"<tr><th>{_e(name)}</th><td>{v['success'] * 100:.2f}</td><td>{v['spl'] * 100:.2f}</td>"
        f"<td>{v['sdtw'] * 100:.2f}</td></tr>"
        for name, v in report.other_rules.items()
    )
    latency = "".join(
        f"<tr><th>{_e(stage)}</th><td>{seconds:.3f}</td></tr>"
        for stage, seconds in report.latency_rows()
    )
    columns = ("episode", "run", "SR", "NE (m)", "SPL", "nDTW", "steps", "tokens", "cost ($)",
               "error")  # fmt: skip
    body = []
    for r in report.rows:
        link = pages.get(r.trace or "")
        name = f'<a href="{_e(link)}">{_e(r.episode_id)}</a>' if link else _e(r.episode_id)
        values = (r.episode_id, r.run, r.success, r.navigation_error, r.spl, r.ndtw, r.steps,
                  r.total_tokens, r.cost_usd, r.error_type or "")  # fmt: skip
        shown = [name, *(_e(_number(v, k)) for v, k in zip(values[1:], _SCALES, strict=True))]
        cells = "".join(f'<td data-v="{_e("" if v is None else v)}">{s}</td>'
                        for v, s in zip(values, shown, strict=True))  # fmt: skip
        body.append(f'<tr class="{"error" if r.error else "ok"}">{cells}</tr>')
    title = f"fastsmartway evaluation: {report.episodes} episodes x {report.runs} run(s)"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>
<style>{_STYLE} .figure{{width:430px}} .figure svg{{width:100%;height:auto}} th{{cursor:pointer}}
tr.error td{{background:#fff0f0}} dt{{font-weight:600;margin-top:4px}} dd{{margin:0 0 0 16px}}
</style></head>
<body><header><h1>{_e(title)}</h1></header>
<main><section id="summary">{opening}</section>
<h2>Metrics</h2>{_metrics(report)}
<h2>Under both success rules, from the same rows</h2>
<table id="rules"><tr><th>rule</th><th>SR</th><th>SPL</th><th>SDTW</th></tr>{rules}</table>
<h2>Time, tokens and cost</h2>
<table id="latency"><tr><th>per step</th><th>seconds</th></tr>{latency}</table>
{"".join(f"<p>{_inline(line)}</p>" for line in report.usage_lines())}
<h2>Settings</h2>{_settings(report)}
<h2>Figures</h2>{_figures(report.rows)}
<h2>Episodes</h2>{unmade}
<label><input type="checkbox" id="errors-only"> errors only</label> (click a column to sort;
SR, SPL and nDTW x100)
<table id="episodes"><thead><tr>{"".join(f"<th>{_e(c)}</th>" for c in columns)}</tr></thead>
<tbody>{"".join(body)}</tbody></table>
</main><script>{_SORT_SCRIPT}</script></body></html>
"""


_SCALES = (1.0, 100.0, 1.0, 100.0, 100.0, 1.0, 1.0, None, 1.0)
"""The episode table's columns after the first: x100 for SR, SPL, nDTW as report.md prints
them; None for dollars (four decimals)."""


def _number(value: Any, scale: float | None) -> Any:
    """A table cell: '-' for none, a fraction x100 or metres to two decimals, dollars to four,
    else as is."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4f}" if scale is None else f"{value * scale:.2f}"
    return value


def write_report_pages(report: Any, folder: str | Path) -> Path:
    """Write each traced episode's page beside its trace and ``report.html`` into ``folder``
    (the eval's output folder, where its rows' traces are relative to)."""
    out = Path(folder)
    pages: dict[str, str] = {}
    failed: dict[str, str] = {}
    for row in report.rows:
        if row.trace and row.trace not in pages and (out / row.trace).is_file():
            try:
                page = write_episode_page(out / row.trace)
            except Exception as err:  # a trace that cannot be drawn gets no page; the report
                failed[row.trace] = f"{type(err).__name__}: {err}"  # page lists it and why
                continue
            pages[row.trace] = page.relative_to(out).as_posix()
    path = out / "report.html"
    path.write_text(report_page(report, pages, failed), encoding="utf-8")
    return path


def _compare_figures(comparisons: list[dict[str, Any]], labels: dict[str, str]) -> str:
    """The per-metric differences with their intervals, and the per-episode outcome changes,
    as inline SVG (the ``plots`` extra), or a line saying how to get them."""
    plt = _pyplot()
    if plt is None:
        return _NO_PLOTS

    figures = []
    for c in comparisons:
        names = [n for n in c["metrics"] if n not in ("navigation_error", "path_length")]
        fig, (left, right) = plt.subplots(1, 2, figsize=(8.4, 2.9))
        diffs = [c["metrics"][n]["diff"] * 100 for n in names]
        lows = [d - c["metrics"][n]["ci95"][0] * 100 for d, n in zip(diffs, names, strict=True)]
        highs = [c["metrics"][n]["ci95"][1] * 100 - d for d, n in zip(diffs, names, strict=True)]
        left.errorbar(range(len(names)), diffs, yerr=[lows, highs], fmt="o", color="#2a7ae2",
                      capsize=4)  # fmt: skip
        left.axhline(0.0, color="#888", linewidth=0.8)
        left.set_xticks(range(len(names)), [labels[n] for n in names])
        left.set_title("B - A (x100), 95% intervals")
        mc = c["metrics"].get("success", {}).get("mcnemar", {"a_only": 0, "b_only": 0})
        right.bar(["succeeds only in A", "succeeds only in B"], [mc["a_only"], mc["b_only"]],
                  color=["#c0392b", "#27ae60"])  # fmt: skip
        right.set_title(f"per-episode outcome changes ({c['pairs']} pairs)")
        right.set_ylabel("episodes")
        figures.append(f'<div class="figure wide">{_svg(plt, fig)}</div>')
    return "".join(figures)


def compare_page(
    result: dict[str, Any], comparisons: list[dict[str, Any]], labels: dict[str, str]
) -> str:
    """``compare.html``: self-contained (inline style and SVG, no request beyond the page)."""
    sections = []
    for c in comparisons:
        a, b = c["folders"]
        rows = []
        for name, m in c["metrics"].items():
            k = 1.0 if name in ("navigation_error", "path_length") else 100.0
            rows.append(
                f"<tr><th>{_e(labels[name])}</th><td>{m['a'] * k:.2f}</td><td>{m['b'] * k:.2f}"
                f"</td><td>{m['diff'] * k:+.2f} [{m['ci95'][0] * k:+.2f}, {m['ci95'][1] * k:+.2f}]"
                "</td></tr>"
            )
        mc = c["metrics"].get("success", {}).get("mcnemar")
        test = (f"<p>McNemar (success): {mc['a_only']} only in A, {mc['b_only']} only in B; "
                f"exact two-sided p = {mc['p']:.4g}.</p>") if mc else ""  # fmt: skip
        notes = "".join(f"<li>{_e(n)}</li>" for n in c["notes"])
        sections.append(
            f"<section><h2>{_e(b)} against {_e(a)}</h2><p>{c['pairs']} pairs.</p>"
            "<table><tr><th>metric</th><th>A</th><th>B</th><th>B - A [95% interval]</th></tr>"
            f"{''.join(rows)}</table>{test}<ul>{notes}</ul></section>"
        )
    title = f"fastsmartway comparison: {len(result['folders'])} folders"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>
<style>{_STYLE} .figure.wide{{width:860px}} .figure svg{{width:100%;height:auto}}</style></head>
<body><header><h1>{_e(title)}</h1><p>SR, SPL, nDTW, SDTW, OSR x100; NE and TL in metres; pairs
matched by episode and run; intervals: a paired bootstrap over episodes (docs/evaluation.md,
"Comparing runs").</p></header>
<main>{"".join(sections)}<h2>Figures</h2>{_compare_figures(comparisons, labels)}</main>
</body></html>
"""


def write_compare_page(result: dict[str, Any], out: str | Path) -> Path:
    """``compare.html`` into ``out`` for ``compare.json``'s content."""
    from .eval.compare import LABELS, comparisons_of

    path = Path(out) / "compare.html"
    path.write_text(compare_page(result, comparisons_of(result), LABELS), encoding="utf-8")
    return path
