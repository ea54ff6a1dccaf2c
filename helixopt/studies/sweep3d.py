"""The 3-D card's run (``kind = "three_d"``): the study over benches, its tables and figures.

``helixopt run problems/three_d.toml --out DIR`` opens :class:`ThreeDReportCard`: the card's
benches (:meth:`ThreeDCard.seeds`) each design D²-OIC-3D from their own data on every coil
system and follow every path with every controller
(:func:`~helixopt.studies.sweep.sweep_benches3d`, on ``jobs`` local processes). It writes

- ``metrics.json``: the settings that ran (:meth:`ThreeDCard.settings`, what ``helixopt
  inspect`` prints), every row, the designs' CV errors and certificates, and the Monte Carlo
  statistics (:func:`~helixopt.studies.sweep.monte_carlo3d`);
- ``table.txt``: :func:`~helixopt.studies.three_d.metrics_table` and the Monte Carlo table;
- ``report.md`` with the figures (mean 3-D error and end gap of every run, per path), drawn by
  the figure callback ``helixopt run`` passes (the studio's), or listed without one;
- ``sweep_runs.jsonl``: each bench as it finished (``helixopt sweep CARD --runs N --resume``
  resumes from it).

``helixopt sweep problems/three_d.toml --runs N --jobs 2 --out DIR`` runs N benches instead.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from helixopt.cards.common import FigureCallback
from helixopt.core.atomic import write_text_atomic
from helixopt.core.jsonio import dumps
from helixopt.studies.experiment_cards import ThreeDCard
from helixopt.studies.sweep import monte_carlo_table, sweep_benches3d
from helixopt.studies.three_d import metrics_table

__all__ = ["ThreeDReportCard", "figure_specs"]


def figure_specs(rows: Sequence[Mapping[str, Any]], success_end_gap_um: float) -> dict[str, Any]:
    """The report's figures as data: per path, each run's mean 3-D error and end gap.

    Parameters
    ----------
    rows : sequence of Mapping
        :func:`~helixopt.studies.three_d.run_experiments`' rows.
    success_end_gap_um : float
        The success threshold on the end gap, µm (a dashed line).

    Returns
    -------
    dict
        ``{"mean_error": spec, "end_gap": spec}`` (see :mod:`helixopt.studio.card_plots`).
    """
    benches = list(dict.fromkeys((r["system"], r["seed"]) for r in rows))
    index = {b: i for i, b in enumerate(benches)}
    xlabel = "run: " + ", ".join(f"{i} = {s} #{b}" for (s, b), i in index.items())
    if len(xlabel) > 90:
        xlabel = f"run ({len(benches)} benches × systems, in metrics.json's order)"

    def panels(metric: str, ylabel: str, hline: float | None) -> list[dict[str, Any]]:
        out = []
        for path in dict.fromkeys(r["path"] for r in rows):
            series = []
            for ctrl in dict.fromkeys(r["controller"] for r in rows):
                sel = [r for r in rows if (r["path"], r["controller"]) == (path, ctrl)]
                x = [index[(r["system"], r["seed"])] for r in sel]
                series.append({"x": x, "y": [r[metric] for r in sel], "label": ctrl, "style": "o"})
            spec = {"title": path, "ylabel": f"{path}: {ylabel}", "xlabel": xlabel, "yscale": "log",
                    "series": series}  # fmt: skip
            if hline is not None:
                spec["hlines"] = [{"y": hline, "label": f"success: end within {hline:g} µm"}]
            out.append(spec)
        return out

    return {
        "mean_error": {"title": "mean 3-D distance to the path per run",
                       "panels": panels("mean_um", "mean error, µm", None)},
        "end_gap": {"title": "end gap per run",
                    "panels": panels("end_gap_um", "end gap, µm", success_end_gap_um)},
    }  # fmt: skip


class ThreeDReportCard(ThreeDCard):
    """Handler of ``kind = "three_d"`` cards: the Monte Carlo over benches and its report."""

    #: ``helixopt run`` passes its figure callback (see :mod:`helixopt.studio.card_plots`).
    draws_figures = True

    def run(
        self, out_dir: str | Path, *, progress: bool = True, figures: FigureCallback | None = None
    ) -> dict[str, Any]:
        """Run the card's benches and write ``metrics.json``, ``table.txt`` and ``report.md``.

        Parameters
        ----------
        out_dir : str or pathlib.Path
            Output folder (created).
        progress : bool, optional
            Show a progress bar over benches and the files written.
        figures : callable, optional
            ``figures(name, spec, out_dir) -> file name``; without it the report lists them.

        Returns
        -------
        dict
            The Monte Carlo statistics (:func:`~helixopt.studies.sweep.monte_carlo3d`), the
            back end and the files written.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        result = sweep_benches3d(self, out_dir=out, progress=progress)
        mc = result["monte_carlo"]
        write_text_atomic(out / "metrics.json", dumps(result, indent=2) + "\n")
        table = metrics_table(result["rows"]) + "\n\n" + monte_carlo_table(mc) + "\n"
        write_text_atomic(out / "table.txt", table)
        lines = [f"# helixopt 3-D: {self.card.name}", ""]
        if self.card.description:
            lines += [self.card.description, ""]
        lines += [
            f"{self.benches} bench(es) (seeds {list(self.seeds)}) on "
            f"{', '.join(self.systems)}; controllers {', '.join(self.controllers)}; "
            f"success = end within {mc['success_end_gap_um']:g} µm. Means over benches and "
            "systems in µm (`helixopt inspect` on the card lists every setting).",
            "",
            "```",
            table.rstrip("\n"),
            "```",
            "",
        ]
        files = ["metrics.json", "table.txt", "report.md"]
        for name, spec in figure_specs(result["rows"], mc["success_end_gap_um"]).items():
            if figures is None:
                lines.append(f"- figure `{name}`: {spec['title']} (not drawn)")
            else:
                png = figures(name, spec, out)
                files.append(png)
                lines += [f"![{spec['title']}]({png})", ""]
        write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
        if progress:
            print(f"wrote {', '.join(str(out / f) for f in files)}")
        return {"monte_carlo": mc, "backend": result["backend"], "files": files}
