"""Opening a card: the handler of each card kind, from the floor that defines it.

Handlers live where their work is: the generic problem cards (allocation, VRFT, SVR) and the lab
card beside the code they drive, the experiment card in the studio (it writes the study's report).
This top floor is the only place that knows them all, so the lower floors never import upward.
A kind's module is imported only when a card of that kind is opened, so ``helixopt inspect`` on
an allocation card never imports OpenCV.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from helixopt.core.cards import Card, CardHandler, load_card

__all__ = ["HANDLERS", "open_card", "load_card"]

#: Card kind -> ``"module:Class"`` of its handler (every module on a floor below, or this one).
HANDLERS: dict[str, str] = {
    "allocation": "helixopt.cards.allocation_card:AllocationCard",
    "experiment": "helixopt.studio.demo:ExperimentReportCard",
    "lab": "helixopt.lab.design:LabDesignCard",
    "lab3d": "helixopt.lab.design3d:Lab3DDesignCard",
    "svr": "helixopt.cards.svr_card:SVRCard",
    "three_d": "helixopt.studies.sweep3d:ThreeDReportCard",
    "vrft": "helixopt.cards.vrft_card:VRFTCard",
}


def open_card(source: str | Path | Mapping[str, Any] | Card) -> CardHandler:
    """Load a card and build the handler of its kind.

    Parameters
    ----------
    source : str, pathlib.Path, Mapping or Card
        The card (a TOML file, its parsed tables, or a :class:`~helixopt.core.cards.Card`).

    Returns
    -------
    CardHandler
        E.g. an ``AllocationCard``, with ``inspect()`` and ``run(out_dir)``.

    Raises
    ------
    ConfigError
        The card is missing, not TOML, of an unknown kind, or wrong for its kind.
    """
    card = source if isinstance(source, Card) else load_card(source)
    module_name, _, class_name = HANDLERS[card.kind].partition(":")
    handler = getattr(importlib.import_module(module_name), class_name)
    return handler.from_card(card)
