"""The report as a list of format-neutral blocks, rendered to HTML by :mod:`ggd_flow.report.html` and
to Markdown by :mod:`ggd_flow.report.markdown`, so both say the same things.

Text in blocks is plain (the renderers escape it); ``Paragraph`` may contain ``**bold**`` and
``[label](#anchor)`` links, the only markup both renderers translate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ggd_flow.report.tables import PaperTable


@dataclass(frozen=True)
class Heading:
    level: int
    text: str
    anchor: str = ""


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Table:
    """A plain table: ``header`` then ``rows`` of text cells."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""


@dataclass(frozen=True)
class GroupedTable:
    """A table in the paper's layout (column groups per sequence)."""

    table: PaperTable


@dataclass(frozen=True)
class Image:
    """A picture beside the page: ``path`` relative to the page."""

    path: str
    alt: str
    caption: str = ""


@dataclass(frozen=True)
class Code:
    """Preformatted text (parameters as JSON), optionally folded away under ``summary``."""

    text: str
    summary: str = ""


@dataclass(frozen=True)
class Viewer:
    """The interactive 3D view: one scene per sequence (name -> script path relative to the page)."""

    scenes: dict = field(default_factory=dict)
    licence: str = ""
    """Path of the vendored library's licence file, relative to the page."""


Block = Heading | Paragraph | Bullets | Table | GroupedTable | Image | Code | Viewer
