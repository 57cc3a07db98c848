"""The report as Markdown (GitHub flavour): the same blocks as the HTML page, pictures linked beside it.

Markdown tables have one header row, so a grouped table puts the group names in the header (over
each group's first column) and the metric labels in a bold first row.
"""

from __future__ import annotations

from ggd_flow.report.document import Block, Bullets, Code, GroupedTable, Heading, Image, Paragraph, Table, Viewer
from ggd_flow.report.tables import PaperTable, footnote, formatted_cells, header_rows


def _row(cells: list[str] | tuple[str, ...]) -> str:
    return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"


def _table(header: list[str] | tuple[str, ...], rows: list) -> list[str]:
    rule = [":---"] + ["---:"] * (len(header) - 1)
    return [_row(header), _row(rule)] + [_row(row) for row in rows]


def grouped_table(table: PaperTable) -> list[str]:
    groups, labels = header_rows(table)
    lines = [f"**{table.title}**" + (f" {table.caption}" if table.caption else ""), ""]
    lines += _table(groups, [[f"**{label}**" if label else "" for label in labels]] + formatted_cells(table))
    note = footnote(table)
    return lines + ([f"\n{note}"] if note else [])


def block_markdown(block: Block) -> list[str]:
    if isinstance(block, Heading):
        target = [f'<a id="{block.anchor}"></a>', ""] if block.anchor else []
        return target + ["#" * block.level + " " + block.text]
    if isinstance(block, Paragraph):
        return [block.text]
    if isinstance(block, Bullets):
        return [f"- {item}" for item in block.items]
    if isinstance(block, Table):
        return ([f"*{block.caption}*", ""] if block.caption else []) + _table(block.header, block.rows)
    if isinstance(block, GroupedTable):
        return grouped_table(block.table)
    if isinstance(block, Image):
        return [f"![{block.alt}]({block.path})"] + ([f"*{block.caption}*"] if block.caption else [])
    if isinstance(block, Code):
        return ([f"<details><summary>{block.summary}</summary>", ""] if block.summary else []) + \
            ["```json", block.text, "```"] + (["", "</details>"] if block.summary else [])
    if isinstance(block, Viewer):
        return ["The interactive 3D view (trajectories and map of " + ", ".join(block.scenes) + ") is in report.html."]
    raise TypeError(f"no Markdown for block {type(block).__name__}")


def render_markdown(title: str, blocks: list[Block]) -> str:
    parts = [f"# {title}"] + ["\n".join(block_markdown(block)) for block in blocks]
    return "\n\n".join(parts) + "\n"
