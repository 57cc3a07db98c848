"""The report as one HTML page: styles inline, pictures and 3D scenes beside it (relative links),
three.js inline (see :mod:`ggd_flow.report.viewer`), so it opens offline from ``file://``.

The page checks itself once loaded and writes the outcome into ``#page-check`` (shown in the
footer, read by the headless-browser test): pictures loaded, whether the 3D view drew, script errors.
"""

from __future__ import annotations

import html
import json
import re

from ggd_flow.report.document import Block, Bullets, Code, GroupedTable, Heading, Image, Paragraph, Table, Viewer
from ggd_flow.report.tables import NOT_AVAILABLE, NOT_RUN, PaperTable, footnote, formatted_cells
from ggd_flow.report.viewer import THREE_VERSION, three_import_map, viewer_module

STYLE = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: #1d2329; margin: 0; background: #fff; }
main { max-width: 1180px; margin: 0 auto; padding: 12px 24px 40px; }
h1 { font-size: 26px; margin: 18px 0 4px; }
h2 { font-size: 21px; margin: 34px 0 8px; border-bottom: 2px solid #dde2e8; padding-bottom: 4px; }
h3 { font-size: 16px; margin: 20px 0 6px; color: #38424c; }
nav { font-size: 14px; color: #56616c; margin-bottom: 8px; } nav a { margin-right: 14px; }
a { color: #1f6fd1; text-decoration: none; } a:hover { text-decoration: underline; }
code { background: #f1f3f5; padding: 0 3px; border-radius: 3px; font-size: 13px; }
table { border-collapse: collapse; margin: 6px 0 4px; font-size: 13.5px; font-variant-numeric: tabular-nums; }
th, td { padding: 3px 9px; border-bottom: 1px solid #e3e7eb; text-align: right; white-space: nowrap; }
th { background: #f6f8fa; font-weight: 600; } th.group { text-align: center; border-left: 1px solid #cfd6dd; }
td.first, th.first { text-align: left; } td.edge, th.edge { border-left: 1px solid #cfd6dd; }
td.missing { color: #9aa3ad; font-style: italic; } tbody tr:nth-child(even) { background: #fafbfc; }
figure { margin: 10px 0 18px; } figcaption { font-size: 13.5px; color: #56616c; margin: 2px 0 4px; }
figcaption b { color: #1d2329; } img { max-width: 100%; height: auto; border: 1px solid #eceff2; }
.scroll { overflow-x: auto; } .note { font-size: 12.5px; color: #56616c; margin: 0; }
details { margin: 4px 0; } summary { cursor: pointer; color: #38424c; }
pre { background: #f6f8fa; padding: 8px; overflow-x: auto; font-size: 12.5px; }
#viewer { border: 1px solid #dde2e8; border-radius: 6px; padding: 8px; }
#viewer canvas { width: 100%; height: 480px; display: block; background: #f4f5f7; cursor: grab; }
.viewer-bar { display: flex; flex-wrap: wrap; gap: 14px; align-items: center; font-size: 14px; margin-bottom: 6px; }
.viewer-bar .hint, .viewer-info { color: #56616c; font-size: 12.5px; }
.swatch { display: inline-block; width: 18px; height: 3px; vertical-align: middle; margin-right: 3px; }
footer { margin-top: 30px; font-size: 12.5px; color: #6b7680; }
"""

CHECK_SCRIPT = """
window.ggdErrors = [];
window.addEventListener('error', (e) => window.ggdErrors.push(String(e.message || e)));
window.addEventListener('unhandledrejection', (e) => window.ggdErrors.push(String((e.reason && e.reason.message) || e.reason)));
window.addEventListener('load', () => {
  const started = Date.now();
  const check = () => {
    const viewer = document.getElementById('viewer');
    const state = viewer ? viewer.dataset.state || 'starting' : 'none';
    if ((state === 'starting' || state === 'loading') && Date.now() - started < 15000) { setTimeout(check, 100); return; }
    const images = Array.from(document.images);
    const broken = images.filter((img) => !(img.complete && img.naturalWidth > 0)).map((img) => img.getAttribute('src'));
    const out = document.getElementById('page-check');
    Object.assign(out.dataset, { images: images.length, broken: JSON.stringify(broken), viewer: state,
      drawnPixels: viewer ? viewer.dataset.drawnPixels || '0' : '0', errors: JSON.stringify(window.ggdErrors), done: 'yes' });
    out.textContent = `Page check: ${images.length - broken.length} of ${images.length} pictures loaded` +
      (broken.length ? ` (missing: ${broken.join(', ')})` : '') + `; 3D view: ${state}` +
      `; ${window.ggdErrors.length ? 'script errors: ' + window.ggdErrors.join(' | ') : 'no script errors'}.`;
  };
  check();
});
"""


def inline(text: str) -> str:
    """Escape ``text`` and translate the blocks' markup: `code`, **bold**, *italic*, [label](target)."""
    out = html.escape(text, quote=True)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)
    out = re.sub(r"\*([^*]+)\*", r"<em>\1</em>", out)
    return re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", r'<a href="\2">\1</a>', out)


def _classes(classes: list[str]) -> str:
    return f' class="{" ".join(classes)}"' if classes else ""


def _cell(text: str, classes: list[str]) -> str:
    missing = ["missing"] if text in (NOT_RUN, NOT_AVAILABLE) else []
    return f"<td{_classes(classes + missing)}>{inline(text)}</td>"


def _header(text: str, classes: list[str]) -> str:
    return f"<th{_classes(classes)}>{inline(text)}</th>"


def grouped_table(table: PaperTable) -> str:
    """Two header rows: one cell per column group spanning its metrics, then the metric labels."""
    width = len(table.metrics)
    top = [f'<th class="first" rowspan="2">{inline(table.cells.index.name or "")}</th>']
    top += [f'<th class="group" colspan="{width}">{inline(group)}</th>' for group in table.groups]
    labels = [_header(metric.label, ["edge"] if i % width == 0 else [])
              for i, metric in enumerate(list(table.metrics) * len(table.groups))]
    body = []
    for row in formatted_cells(table):
        cells = [_cell(row[0], ["first"])] + [_cell(text, ["edge"] if i % width == 0 else []) for i, text in enumerate(row[1:])]
        body.append("<tr>" + "".join(cells) + "</tr>")
    note = footnote(table)
    return (f'<figure><figcaption><b>{inline(table.title)}</b> {inline(table.caption)}</figcaption><div class="scroll">'
            f'<table><thead><tr>{"".join(top)}</tr><tr>{"".join(labels)}</tr></thead><tbody>{"".join(body)}</tbody></table>'
            f'</div>{f"<p class=note>{inline(note)}</p>" if note else ""}</figure>')


def plain_table(table: Table) -> str:
    head = "".join(_header(text, ["first"] if i == 0 else []) for i, text in enumerate(table.header))
    body = "".join("<tr>" + "".join(_cell(text, ["first"] if i == 0 else []) for i, text in enumerate(row)) + "</tr>" for row in table.rows)
    caption = f"<figcaption>{inline(table.caption)}</figcaption>" if table.caption else ""
    return f'<figure>{caption}<div class="scroll"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div></figure>'


def viewer_section(viewer: Viewer) -> str:
    """The 3D view's controls and canvas, the import map serving three.js, and the viewer module."""
    layers = (("reference", "ground truth", "#333333"), ("estimate", "estimate", "#1f6fd1"), ("map", "map (Gaussian centres)", ""))
    boxes = "".join(
        f'<label><input type="checkbox" data-layer="{name}" checked> '
        + (f'<span class="swatch" style="background:{colour}"></span>' if colour else "") + f"{label}</label>"
        for name, label, colour in layers)
    licence = f' (<a href="{html.escape(viewer.licence)}">MIT licence</a>)' if viewer.licence else ""
    return (
        f'<section id="viewer" data-scenes="{html.escape(json.dumps(viewer.scenes), quote=True)}">'
        f'<div class="viewer-bar"><label>sequence <select></select></label>{boxes}'
        '<span class="hint">drag: orbit · right- or shift-drag: pan · wheel: zoom · double-click: reset</span></div>'
        '<canvas></canvas><div class="viewer-info"></div>'
        f'<p class="note">Drawn with three.js r{THREE_VERSION.split(".")[1]}{licence}, inlined in this page; '
        'poses and map are aligned onto the ground truth where there is one.</p></section>\n'
        f'<script type="importmap">{three_import_map()}</script>\n'
        f'<script type="module">\n{viewer_module()}</script>'
    )


def block_html(block: Block) -> str:
    if isinstance(block, Heading):
        ident = f' id="{html.escape(block.anchor)}"' if block.anchor else ""
        return f"<h{block.level}{ident}>{inline(block.text)}</h{block.level}>"
    if isinstance(block, Paragraph):
        return f"<p>{inline(block.text)}</p>"
    if isinstance(block, Bullets):
        return "<ul>" + "".join(f"<li>{inline(item)}</li>" for item in block.items) + "</ul>"
    if isinstance(block, Table):
        return plain_table(block)
    if isinstance(block, GroupedTable):
        return grouped_table(block.table)
    if isinstance(block, Image):
        caption = f"<figcaption>{inline(block.caption)}</figcaption>" if block.caption else ""
        return f'<figure><img src="{html.escape(block.path, quote=True)}" alt="{html.escape(block.alt, quote=True)}">{caption}</figure>'
    if isinstance(block, Code):
        pre = f"<pre>{html.escape(block.text)}</pre>"
        return f"<details><summary>{inline(block.summary)}</summary>{pre}</details>" if block.summary else pre
    if isinstance(block, Viewer):
        return viewer_section(block)
    raise TypeError(f"no HTML for block {type(block).__name__}")


def render_html(title: str, blocks: list[Block]) -> str:
    """The complete page."""
    contents = " ".join(f'<a href="#{html.escape(b.anchor)}">{inline(b.text)}</a>'
                        for b in blocks if isinstance(b, Heading) and b.level == 2 and b.anchor)
    body = "\n".join(block_html(block) for block in blocks)
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{html.escape(title)}</title><style>{STYLE}</style><script>{CHECK_SCRIPT}</script></head>\n"
        f"<body><main><h1>{html.escape(title)}</h1><nav>{contents}</nav>\n{body}\n"
        '<footer><p id="page-check">Page check: running (needs JavaScript).</p></footer></main></body></html>\n'
    )
