"""The lab workflow's commands: ``protocol``, ``design``, ``evaluate``, ``export-c``.

::

    helixopt protocol acquisition CARD --out DIR   schedule.csv + manifest.json to play
    helixopt protocol vrft BUNDLE --out FILE       heading schedule(s) of the VRFT experiment
    helixopt design CARD --out DIR                 bundle (+ report.md) from the card's [data]
    helixopt evaluate LOG [--path FILE]            the paper's metrics of a run log
    helixopt export-c BUNDLE --out DIR             C code of the bundle's allocation QP
    helixopt inspect BUNDLE                        what a controller bundle holds

Each command imports what it needs only when it runs. A 3-D lab card (``kind = "lab3d"``), a
3-D bundle (its manifest has ``dimension``) and a 3-D run log (its manifest says ``dimension =
3``) go to the 3-D workflow (:mod:`helixopt.lab.protocols3d`, :mod:`helixopt.lab.design3d`,
:mod:`helixopt.lab.evaluate3d`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_lab_commands", "inspect_bundle"]


def inspect_bundle(folder: str | Path) -> str:
    """The text ``helixopt inspect BUNDLE`` prints.

    The bundle is read by :func:`helixopt.runtime.bundle.load_bundle`, the one validation
    :meth:`helixopt.runtime.Runtime.load` runs too: ``inspect`` accepts exactly the bundles the
    runtime runs, and prints the limits of the coil system the runtime allocates with. A 3-D
    bundle is read by :func:`helixopt.runtime.bundle3d.load_bundle3d`, the validation of
    :meth:`helixopt.runtime.runtime3d.Runtime3D.load`.
    """
    from helixopt.runtime.bundle import bundle_dimension

    if bundle_dimension(folder) == 3:
        from helixopt.runtime.bundle3d import load_bundle3d

        return load_bundle3d(folder).describe()
    from helixopt.runtime.bundle import load_bundle

    return load_bundle(folder).describe()


def _is_lab3d(card: str) -> bool:
    from helixopt.lab.card3d import card_kind

    return card_kind(card) == "lab3d"


def _cmd_protocol(args: argparse.Namespace) -> int:
    from helixopt.lab import protocols as lw

    if args.kind == "acquisition":
        if _is_lab3d(args.source):
            from helixopt.lab.protocols3d import protocol_acquisition3d

            out = protocol_acquisition3d(args.source, args.out)
        else:
            out = lw.protocol_acquisition(args.source, args.out)
        print(f"wrote {out / 'schedule.csv'} and {out / 'manifest.json'}")
    else:
        import json

        from helixopt.core.datafiles import manifest_path
        from helixopt.lab.protocols3d import protocol_vrft3d
        from helixopt.runtime.bundle import bundle_dimension

        if bundle_dimension(args.source) == 3:
            if args.pilot is not None or args.pilot_iv is not None:
                from helixopt.core.exceptions import ConfigError

                raise ConfigError(
                    f"{args.source}: a 3-D bundle: --pilot/--pilot-iv (an experiment designed "
                    "to certify) are 2-D only; run the direction schedule without them"
                )
            files = protocol_vrft3d(args.source, args.out)
        else:
            files = lw.protocol_vrft(
                args.source, args.out, pilot=args.pilot, pilot_iv=args.pilot_iv
            )
        for p in files:
            print(f"wrote {p}")
        print(json.loads(manifest_path(files[0]).read_text(encoding="utf-8"))["headline"])
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    if _is_lab3d(args.card):
        from helixopt.lab.design3d import design_from_card3d

        s3 = design_from_card3d(args.card, args.out)
        out = Path(args.out)
        print(f"stage {s3['stage']}: wrote {out / 'bundle'}, {out / 'report.md'}")
        return 0
    from helixopt.lab.design import design_from_card

    def figure(folder: Path) -> None:  # drawn into the new output, swapped in with it
        _figure(args.card, folder)

    summary = design_from_card(args.card, args.out, extra=None if args.no_figures else figure)
    out = Path(args.out)
    print(f"stage {summary['stage']}: wrote {out / 'bundle'}, {out / 'report.md'}")
    return 0


def _figure(card: Any, out: Path) -> None:
    """Fig. 8 of the design: measured (motion, command) pairs and the fitted feedforward."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from helixopt.datadriven.acquisition import dataset_from_schedule
    from helixopt.datadriven.logs import read_schedule, read_trajectory
    from helixopt.lab.card import LabCard
    from helixopt.runtime.bundle import load_bundle

    lab = LabCard.load(card)
    sched, _ = read_schedule(lab.need("schedule"))
    t, x, y, _, _ = read_trajectory(lab.need("trajectory"))
    ds = dataset_from_schedule(sched, t, x, y)
    ff = load_bundle(out / "bundle").feedforward()
    a = np.linspace(-np.pi, np.pi, 721)
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot(np.degrees(ds.motion_angle), np.degrees(ds.command_angle), ".", label="sets")
    ax.plot(np.degrees(a), np.degrees(ff.predict(a)), "-", label="SVR feedforward")
    ax.set_xlabel("motion direction (deg)")
    ax.set_ylabel("field axis command (deg)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig08_inverse_model.png", dpi=120)
    plt.close(fig)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from helixopt.core.jsonio import dumps
    from helixopt.runtime.log3d import log_dimension

    if log_dimension(args.log) == 3:
        from helixopt.lab.evaluate3d import evaluate_log3d

        if args.path is None:
            from helixopt.core.exceptions import ConfigError

            raise ConfigError(
                f"{args.log}: a 3-D run log: give --path PATH3D.csv (x_um, y_um, z_um)"
            )
        metrics = evaluate_log3d(args.log, path=args.path, body_length=args.body_length)
        print(dumps(metrics, indent=2))
        return 0
    from helixopt.lab.evaluate import evaluate_log

    metrics = evaluate_log(args.log, path=args.path, body_length=args.body_length)

    print(dumps(metrics, indent=2))
    return 0


def _cmd_export_c(args: argparse.Namespace) -> int:
    from helixopt.studio.export_c import export_c

    report = export_c(args.bundle, args.out, build=not args.no_build)
    from helixopt.core.jsonio import dumps

    print(dumps(report, indent=2))
    return 0


def add_lab_commands(sub: Any) -> None:
    """Add the lab workflow's sub-commands to the ``helixopt`` parser."""
    p = sub.add_parser("protocol", help="write a protocol for the rig to play")
    p.add_argument("kind", choices=["acquisition", "vrft"])
    p.add_argument("source", help="a lab card (acquisition) or a stage-1 bundle folder (vrft)")
    p.add_argument("--out", required=True, help="a folder (acquisition) or a CSV file (vrft)")
    p.add_argument("--pilot", default=None, help="vrft: the pilot's run log (design to certify)")
    p.add_argument("--pilot-iv", default=None, help="vrft: the pilot repeat's run log")
    p.set_defaults(func=_cmd_protocol)

    p = sub.add_parser("design", help="design a controller bundle from a lab card's [data] files")
    p.add_argument("card")
    p.add_argument("--out", required=True, help="output folder (bundle/, report.md)")
    p.add_argument("--no-figures", action="store_true", help="skip fig08_inverse_model.png")
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("evaluate", help="the paper's metrics of a run log")
    p.add_argument("log", help="a run log (CSV) written by the runtime")
    p.add_argument(
        "--path", default=None, help="the path file (x_*, y_*; 3-D: also z_*) the run tracked"
    )
    p.add_argument("--body-length", type=float, default=None, help="robot length, m")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("export-c", help="generate (and build) C for a bundle's allocation QP")
    p.add_argument("bundle")
    p.add_argument("--out", required=True, help="output folder for the generated code")
    p.add_argument("--no-build", action="store_true", help="generate only")
    p.set_defaults(func=_cmd_export_c)
