"""Markdown reports with PNG figures, written next to ``metrics.json`` by ``helixopt run``.

A :class:`Report` collects headings, paragraphs, tables and matplotlib figures, then writes
``report.md`` with the figures saved as PNG files in the same folder.

Examples
--------
>>> import tempfile, pathlib
>>> r = Report("Step tests")
>>> r.table([["PID", 1.0]], headers=["controller", "max error (deg)"])
>>> path = r.write(pathlib.Path(tempfile.mkdtemp()))
>>> path.name
'report.md'
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["Report", "format_cell"]


def format_cell(value: Any, digits: int = 3) -> str:
    """Format one table cell: floats to ``digits`` significant digits, others with ``str``."""
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


class Report:
    """An append-only Markdown document with figures.

    Parameters
    ----------
    title : str
        The document's title (level-1 heading).
    """

    def __init__(self, title: str) -> None:
        self.title = title
        self._blocks: list[str] = []
        self._figures: list[tuple[str, Any]] = []

    def heading(self, text: str, level: int = 2) -> None:
        """Add a heading of the given level (2 = section)."""
        self._blocks.append(f"{'#' * level} {text}")

    def text(self, markdown: str) -> None:
        """Add a paragraph of Markdown."""
        self._blocks.append(markdown.strip())

    def table(self, rows: Sequence[Sequence[Any]], headers: Sequence[str]) -> None:
        """Add a table.

        Parameters
        ----------
        rows : sequence of sequences
            Cell values; floats are formatted with :func:`format_cell`.
        headers : sequence of str
            Column titles (with units).
        """
        lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
        lines += ["| " + " | ".join(format_cell(v) for v in row) + " |" for row in rows]
        self._blocks.append("\n".join(lines))

    def figure(self, fig: Any, name: str, caption: str = "") -> None:
        """Add a matplotlib figure, saved as ``<name>.png`` when the report is written."""
        stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
        self._figures.append((stem, fig))
        self._blocks.append(
            f"![{caption or stem}]({stem}.png)" + (f"\n\n*{caption}*" if caption else "")
        )

    def write(self, out_dir: Path, filename: str = "report.md") -> Path:
        """Write the Markdown file and its PNG figures into ``out_dir``.

        Returns
        -------
        pathlib.Path
            The path of the Markdown file.
        """
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        for stem, fig in self._figures:
            fig.savefig(out_dir / f"{stem}.png", dpi=110, bbox_inches="tight")
            try:
                import matplotlib.pyplot as plt

                plt.close(fig)
            except ImportError:  # pragma: no cover - matplotlib is a dependency
                pass
        path = out_dir / filename
        path.write_text(f"# {self.title}\n\n" + "\n\n".join(self._blocks) + "\n", encoding="utf-8")
        return path
