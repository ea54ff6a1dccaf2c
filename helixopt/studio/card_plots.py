"""Draw the figures that card handlers describe as data (``helixopt run`` on vrft/svr cards).

The handlers in ``studies`` never import matplotlib or ``studio``: they describe each figure as
a plain mapping and ``helixopt run`` hands them :func:`draw_figure` to draw it. A spec is::

    {"title": str, "xlabel": str, "ylabel": str, "xscale": "linear" | "log",
     "yscale": ..., "series": [{"x": array, "y": array, "label": str, "style": "-"}],
     "hlines": [{"y": float, "label": str}]}

or ``{"title": str, "panels": [spec, spec, ...]}`` for stacked axes sharing x.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["draw_figure"]


def _draw_axes(ax: Any, spec: Mapping[str, Any]) -> None:
    for s in spec.get("series", ()):
        style = s.get("style", "-")
        x, y = np.asarray(s["x"]), np.asarray(s["y"])
        if style in ("o", "v", "x", "."):
            ax.plot(x, y, style, label=s.get("label"), ms=5)
        else:
            ax.plot(x, y, ls=style, label=s.get("label"), lw=1.3)
    for k, h in enumerate(spec.get("hlines", ())):
        ax.axhline(h["y"], color="k" if k == 0 else "grey", ls="--", lw=1, label=h.get("label"))
    ax.set_xscale(spec.get("xscale", "linear"))
    ax.set_yscale(spec.get("yscale", "linear"))
    ax.set_xlabel(spec.get("xlabel", ""))
    ax.set_ylabel(spec.get("ylabel", ""))
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def draw_figure(name: str, spec: Mapping[str, Any], out_dir: Path) -> str:
    """Draw one figure spec into ``out_dir/<name>.png``.

    Parameters
    ----------
    name : str
        File stem.
    spec : Mapping
        The figure (see the module docstring).
    out_dir : pathlib.Path
        Folder.

    Returns
    -------
    str
        The PNG's file name, for a Markdown link.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    panels = spec.get("panels") or [spec]
    fig, axes = plt.subplots(len(panels), 1, figsize=(6.4, 2.8 * len(panels) + 0.4), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, panel in zip(axes, panels, strict=True):
        _draw_axes(ax, panel)
    axes[0].set_title(spec.get("title", name))
    fig.tight_layout()
    stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
    fig.savefig(Path(out_dir) / f"{stem}.png", dpi=100)
    plt.close(fig)
    return f"{stem}.png"
