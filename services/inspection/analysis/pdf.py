"""The report as a PDF (matplotlib's ``PdfPages``, already a dependency: no HTML engine).

:func:`write_pdf` lays out the report's items (:mod:`services.inspection.report`: ``h1`` /
``h2`` headings, ``p`` paragraphs, ``t`` tables, ``img`` figures by path relative to the report
folder) on A4 portrait pages: text and tables flow top to bottom (long tables continue on the
next page), each figure gets the rest of the page or a page of its own, scaled to fit. Markdown
emphasis (``**bold**``, ```code```) is dropped to plain text. A figure file that is missing is
named on the page instead.
"""

from __future__ import annotations

import re
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["write_pdf"]

A4_IN = (8.27, 11.69)
MARGIN = 0.06
"""Page margin as a fraction of the page."""
LINE = 0.0155
"""One line of 8 pt text as a fraction of the page height."""


def _plain(s: str) -> str:
    return re.sub(r"`(.+?)`", r"\1", re.sub(r"\*\*(.+?)\*\*", r"\1", str(s)))


class _Pages:
    def __init__(self, pdf, plt) -> None:
        self.pdf, self.plt = pdf, plt
        self.fig = None
        self.y = 0.0
        self.n = 0

    def new(self) -> None:
        self.flush()
        self.fig = self.plt.figure(figsize=A4_IN)
        self.y = 1.0 - MARGIN
        self.n += 1
        self.fig.text(0.5, 0.5 * MARGIN, f"{self.n}", ha="center", fontsize=7, color="0.4")

    def flush(self) -> None:
        if self.fig is not None:
            self.pdf.savefig(self.fig)
            self.plt.close(self.fig)
            self.fig = None

    def need(self, h: float) -> None:
        if self.fig is None or self.y - h < MARGIN:
            self.new()

    def text(self, s: str, size: float = 8.0, weight: str = "normal", width: int = 110) -> None:
        lines = textwrap.wrap(_plain(s), width=width) or [""]
        h = LINE * size / 8.0
        for ln in lines:
            self.need(h)
            self.fig.text(MARGIN, self.y - h, ln, fontsize=size, weight=weight,
                          va="bottom", family="sans-serif")
            self.y -= h
        self.y -= 0.4 * h

    def table(self, head: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        cols = [list(map(str, head))] + [[_plain(c) for c in r] for r in rows]
        n = len(cols[0])
        widths = [min(28, max(len(r[i]) if i < len(r) else 0 for r in cols)) for i in range(n)]
        total = max(sum(widths) + 2 * n, 1)
        xs, x = [], MARGIN
        for w in widths:
            xs.append(x)
            x += (1 - 2 * MARGIN) * (w + 2) / total
        size = 7.0 if total < 130 else max(4.5, 7.0 * 130 / total)
        h = LINE * size / 8.0 * 1.15
        for k, row in enumerate(cols):
            if self.fig is None or self.y - h < MARGIN:
                self.new()
                if k > 0:  # repeat the header on a continued table
                    self._row(cols[0], xs, size, h, bold=True)
            self._row(row, xs, size, h, bold=k == 0)
        self.y -= 0.6 * h

    def _row(self, row, xs, size, h, bold) -> None:
        for x, c in zip(xs, row, strict=False):
            self.fig.text(x, self.y - h, c[:40], fontsize=size, va="bottom",
                          weight="bold" if bold else "normal", family="sans-serif")
        self.y -= h

    def image(self, caption: str, path: Path) -> None:
        if not path.is_file():
            self.text(f"[figure missing: {path.name}] {caption}", size=8)
            return
        img = self.plt.imread(str(path))
        ih, iw = img.shape[:2]
        w = 1 - 2 * MARGIN
        h = w * ih / iw * A4_IN[0] / A4_IN[1]
        h = min(h, 1 - 2 * MARGIN - 2 * LINE)
        if self.fig is None or self.y - h - 2 * LINE < MARGIN:
            self.new()
        ax = self.fig.add_axes((MARGIN, self.y - h, w, h))
        ax.imshow(img)
        ax.set_axis_off()
        self.y -= h + 0.3 * LINE
        self.text(caption, size=7.5)


def write_pdf(items: Sequence[tuple[str, Any]], base_dir: str | Path, path: str | Path) -> Path:
    """Write the report ``items`` (see the module docstring) to ``path``; figure paths are
    relative to ``base_dir``. Returns ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages

    base, path = Path(base_dir), Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with PdfPages(path, metadata={"Title": "adit inspection report", "Creator": "adit"}) as pdf:
        pages = _Pages(pdf, plt)
        pages.new()
        for kind, x in items:
            if kind == "h1":
                pages.text(x, size=15, weight="bold", width=60)
            elif kind == "h2":
                pages.need(3 * LINE)
                pages.y -= 0.5 * LINE
                pages.text(x, size=11, weight="bold", width=80)
            elif kind == "p":
                pages.text(x)
            elif kind == "t":
                pages.table(*x)
            elif kind == "img" and x[1]:
                pages.image(x[0], base / x[1])
        pages.flush()
    return path
