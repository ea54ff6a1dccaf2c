"""The ``helixopt`` command line.

Sub-commands::

    helixopt inspect CARD              print a card's formulation, checks and solve report
    helixopt run CARD --out DIR        run a card, write metrics.json, trajectories, report
    helixopt demo [--out DIR] [--json] the default design study, end to end
    helixopt sweep CARD --runs N       Monte Carlo over seeds and disturbance levels
    helixopt track VIDEO --um-per-px X --out FILE   track a robot in a video
    helixopt track --top V --side V --cameras CARD --out FILE.csv   the same in 3-D
    helixopt compare BEFORE AFTER      list the metrics that differ between two study runs
    helixopt protocol | design | evaluate | export-c   the lab workflow (studio.lab_commands)

Each sub-command imports what it needs only when it runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from helixopt.core.exceptions import HelixoptError
from helixopt.core.jsonio import dumps
from helixopt.studio.lab_commands import add_lab_commands, inspect_bundle

__all__ = ["main", "build_parser"]


def _cmd_inspect(args: argparse.Namespace) -> int:
    from helixopt.studio.cards import open_card

    if Path(args.card).is_dir():  # a controller bundle folder
        print(inspect_bundle(args.card))
        return 0
    print(open_card(args.card).inspect())
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from helixopt.studio.cards import open_card

    out = Path(args.out)
    handler = open_card(args.card)  # a bad card is refused before anything is written
    if not getattr(handler, "replaces_out_folder", False):  # a lab design swaps it in whole
        out.mkdir(parents=True, exist_ok=True)
    kwargs = {}
    if getattr(handler, "draws_figures", False):  # vrft/svr cards describe figures as data
        from helixopt.studio.card_plots import draw_figure

        kwargs["figures"] = draw_figure
    metrics = handler.run(out, progress=not args.quiet, **kwargs)
    print(dumps(metrics, indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from helixopt.studio import kernel_warmup

    kernel_warmup.start()  # the compiled kernels load (a first run: compile) while we import
    from helixopt.studio.demo import demo, headline_table

    metrics = demo(Path(args.out), fast=args.fast, progress=not args.quiet, three_d=args.three_d)
    if args.json:
        print(dumps(metrics, indent=2))
    else:
        print(headline_table(metrics))
        if "three_d" in metrics:
            m = metrics["three_d"]
            tilt = m["level_tilt_deg"]
            print(f"\n3-D on the OctoMag (mean/max/altitude/end in um):\n{m['table']}")
            cv = tilt["cv_error_deg"]["elevation"]
            print(
                f"level line: the learned feedforward tilts the axis {tilt['learned']:.1f} deg "
                f"up (elevation CV error {cv:.1f} deg); the oracle's model "
                f"{tilt['oracle']:.1f} deg (it models gravity only; the bench's coil errors and "
                "flow are in the data)"
            )
        print(f"report: {Path(args.out) / 'report.md'}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from helixopt.studies.sweep import sweep

    result = sweep(
        args.card,
        runs=args.runs,
        n_jobs=args.jobs,
        scheduler=args.scheduler,
        out_dir=Path(args.out) if args.out else None,
        progress=not args.quiet,
        resume=args.resume,
        connect_timeout=args.timeout,
    )
    print(dumps(result, indent=2))
    return 0


def _cmd_track(args: argparse.Namespace) -> int:
    views = (args.top, args.side, args.cameras)
    if any(views):  # two views -> a 3-D trajectory (helixopt.vision.stereo)
        if not all(views) or args.video or args.um_per_px is not None or args.fps is not None:
            args.parser.error(
                "two views take --top, --side and --cameras (scales and fps in the "
                "card), not VIDEO, --um-per-px or --fps"
            )
        from helixopt.vision.stereo import track_stereo

        summary = track_stereo(
            args.top, args.side, cameras=args.cameras, out=args.out, progress=not args.quiet
        )
        print(dumps(summary, indent=2))
        return 0
    if args.video is None or args.um_per_px is None:
        args.parser.error("the following arguments are required: video, --um-per-px")
    from helixopt.vision.video import track_video

    summary = track_video(
        args.video,
        um_per_px=args.um_per_px,
        fps=args.fps,
        out=Path(args.out),
        progress=not args.quiet,
    )
    print(dumps(summary, indent=2))
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from helixopt.studio.compare import compare_metrics

    diffs = compare_metrics(args.before, args.after, rtol=args.rtol)
    for key, a, b in diffs:
        print(f"{key}: {a!r} -> {b!r}")
    print(f"{len(diffs)} metric(s) differ" if diffs else "identical (wall times aside)")
    return 1 if diffs else 0


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of the ``helixopt`` command.

    Returns
    -------
    argparse.ArgumentParser
        The parser with its sub-commands.
    """
    parser = argparse.ArgumentParser(
        prog="helixopt",
        description="Design, inspect and validate D²-OIC controllers for helical microrobots.",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("inspect", help="print a card's problem, checks and solve report")
    p.add_argument("card", help="a problem card (TOML) or a controller bundle folder")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("run", help="run a card and write its results")
    p.add_argument("card")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("demo", help="the default design study: TS design, validation, HS transfer")
    p.add_argument("--out", default="helixopt-demo", help="output folder (default helixopt-demo)")
    p.add_argument("--fast", action="store_true", help="a smaller workload, for smoke tests")
    p.add_argument("--json", action="store_true", help="print all metrics as JSON, not the table")
    p.add_argument(
        "--3d", dest="three_d", action="store_true",
        help="add the 3-D section: D2-OIC-3D on the OctoMag from one bench's data (~13 s CPU)",
    )  # fmt: skip
    p.add_argument(
        "-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help="no progress"
    )
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("sweep", help="Monte Carlo over seeds and disturbance levels")
    p.add_argument("card")
    p.add_argument("--runs", type=int, required=True)
    p.add_argument("--jobs", type=int, default=-1, help="local worker processes (default all)")
    p.add_argument("--scheduler", default=None, help="a Dask scheduler address (tcp://host:port)")
    p.add_argument("--out", default=None, help="folder for the aggregated results")
    p.add_argument("--resume", action="store_true", help="skip the runs kept in --out")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to reach the scheduler")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("track", help="track a robot in a microscope video (or two: 3-D)")
    p.add_argument("video", nargs="?")
    p.add_argument("--um-per-px", type=float, default=None, help="image scale, µm per pixel")
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: from the file)")
    p.add_argument("--out", required=True, help="trajectory file (.csv or .npz; 3-D: .csv)")
    p.add_argument("--top", default=None, help="3-D: the top view's video (x-y)")
    p.add_argument("--side", default=None, help="3-D: the side view's video (x-z)")
    p.add_argument("--cameras", default=None, help="3-D: a TOML file with a [cameras] table")
    p.set_defaults(func=_cmd_track, parser=p)

    p = sub.add_parser("compare", help="list the metrics that differ between two study runs")
    p.add_argument("before", help="a metrics.json, or the folder holding it")
    p.add_argument("after", help="a metrics.json, or the folder holding it")
    p.add_argument("--rtol", type=float, default=0.0, help="relative tolerance (default 0)")
    p.set_defaults(func=_cmd_compare)
    add_lab_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``helixopt`` command.

    A user's mistake is one line on stderr, ``helixopt <command>: <ErrorType>: <message>``,
    never a traceback: every :class:`~helixopt.core.exceptions.HelixoptError` (a bad card or
    file, an infeasible problem, ...) and ``numpy.linalg.LinAlgError`` (a degenerate
    calibration or data set) exit with status 2, and Ctrl-C exits with 130. Any other exception
    is a bug in helixopt and keeps its traceback.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success, 2 on a helixopt error (bad card, infeasible problem, ...),
        130 when interrupted.
    """
    import numpy as np

    args = build_parser().parse_args(argv)
    where = f"helixopt {args.command}"
    try:
        return int(args.func(args))
    except HelixoptError as exc:
        print(f"{where}: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return 2
    except np.linalg.LinAlgError as exc:
        print(
            f"{where}: LinAlgError: {_one_line(exc)} (a degenerate calibration or data set: "
            "check that the coils span 3 field directions and that the data vary)",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print(f"{where}: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    """The exception's message on one line (line breaks become ``; ``)."""
    text = str(exc).strip() or type(exc).__name__
    return "; ".join(part.strip() for part in text.splitlines() if part.strip())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
