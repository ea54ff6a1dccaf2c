"""Problem cards: TOML files in ``problems/`` that name a scenario or one optimisation problem.

A card is data, not code. Its ``[card]`` table says what kind of card it is; the rest is read by
the handler of that kind (:func:`helixopt.studio.cards.open_card`) through a :class:`CardReader`,
which converts quantities with units into SI and rejects unknown keys, missing fields and
wrong units with errors that name the file and the key.

Example card::

    [card]
    kind = "allocation"
    name = "30 mT rotating field"

    [coils]
    max_current = "8 A"

The CLI (``helixopt inspect CARD``, ``helixopt run CARD``), the notebooks and the tests all load
cards through :func:`load_card` and :func:`helixopt.studio.cards.open_card`.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from helixopt.core.datafiles import DataTable, read_table, resolve_data_path
from helixopt.core.exceptions import ConfigError
from helixopt.core.units import parse_quantity, show_quantity, show_written

__all__ = [
    "Card",
    "CardReader",
    "CardHandler",
    "CARD_KINDS",
    "describe_settings",
    "load_card",
]

#: The card kinds (the ``kind`` of a card's ``[card]`` table). Their handlers live on the upper
#: floors; :func:`helixopt.studio.cards.open_card` builds the handler of a card's kind.
CARD_KINDS: tuple[str, ...] = ("allocation", "experiment", "lab", "lab3d", "svr", "three_d", "vrft")

_MISSING = object()


@dataclass(frozen=True)
class Card:
    """A parsed problem card.

    Attributes
    ----------
    kind : str
        The card kind, one of :data:`CARD_KINDS`.
    name : str
        Human-readable name.
    description : str
        Free text.
    path : pathlib.Path or None
        Where the card was read from (``None`` for cards built in code).
    data : Mapping[str, Any]
        Every table of the card except ``[card]``.
    """

    kind: str
    name: str
    description: str = ""
    path: Path | None = None
    data: Mapping[str, Any] = field(default_factory=dict)

    def reader(self) -> CardReader:
        """Return a :class:`CardReader` over the card's tables."""
        base = self.path.parent if self.path is not None else None
        return CardReader(dict(self.data), where=str(self.path or self.name), base=base)


class CardHandler(Protocol):
    """What a card kind's handler class provides."""

    @classmethod
    def from_card(cls, card: Card) -> CardHandler:
        """Build the handler from a validated card."""
        ...

    def inspect(self) -> str:
        """Return the formulation, its checks and a solve report as text."""
        ...

    def run(self, out_dir: Path, *, progress: bool = True) -> Mapping[str, Any]:
        """Run the card, write results into ``out_dir`` and return its metrics."""
        ...


class CardReader:
    """Read one TOML table with validation; call :meth:`finish` to reject unknown keys.

    Parameters
    ----------
    table : dict
        The TOML table.
    where : str
        A location prefix for error messages, e.g. ``"problems/x.toml [coils]"``.
    base : pathlib.Path, optional
        The card's folder: data-file paths (:meth:`data_file`) are relative to it.
    """

    def __init__(self, table: Mapping[str, Any], *, where: str, base: Path | None = None) -> None:
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
        self._table = dict(table)
        self._used: set[str] = set()
        self.where = where
        self.base = base

    def __contains__(self, key: str) -> bool:
        return key in self._table

    def keys(self) -> list[str]:
        """Keys present in the table."""
        return list(self._table)

    def _get(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key in self._table:
            return self._table[key]
        if default is _MISSING:
            raise ConfigError(f"{self.where}: missing required key {key!r}")
        return default

    def _err(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.where}: {key}: {msg}")

    def quantity(self, key: str, dimension: str, default: Any = _MISSING) -> float:
        """A scalar quantity with a unit (``"30 mT"``), returned in SI."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        return parse_quantity(value, dimension, key=f"{self.where}: {key}")

    def quantities(
        self, key: str, dimension: str, default: Any = _MISSING, *, length: int | None = None
    ) -> np.ndarray:
        """A list of quantities, or ``{values = [...], unit = "mT"}``, returned in SI."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if isinstance(value, Mapping):
            extra = set(value) - {"values", "unit"}
            if extra or "values" not in value or "unit" not in value:
                raise self._err(key, 'write it as {values = [...], unit = "..."}')
            unit = value["unit"]
            items = [f"{v} {unit}" for v in _flat_numbers(value["values"], self._err, key)]
            shape = np.shape(value["values"])
        elif isinstance(value, Sequence) and not isinstance(value, str):
            items = list(value)
            shape = (len(items),)
        else:
            raise self._err(key, f"expected a list of quantities, got {value!r}")
        out = np.array(
            [parse_quantity(v, dimension, key=f"{self.where}: {key}") for v in items], dtype=float
        ).reshape(shape)
        if length is not None and out.shape[-1:] != (length,):
            raise self._err(key, f"expected {length} entries per row, got shape {out.shape}")
        return out

    def number(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        low: float | None = None,
        high: float | None = None,
    ) -> float:
        """A plain (dimensionless) number, optionally range-checked."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self._err(key, f"expected a number, got {value!r}")
        value = float(value)
        if not np.isfinite(value):
            raise self._err(key, "must be finite")
        if low is not None and value < low:
            raise self._err(key, f"must be >= {low}, got {value}")
        if high is not None and value > high:
            raise self._err(key, f"must be <= {high}, got {value}")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, low: int | None = None) -> int:
        """An integer, optionally with a lower bound."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._err(key, f"expected an integer, got {value!r}")
        if low is not None and value < low:
            raise self._err(key, f"must be >= {low}, got {value}")
        return int(value)

    def string(
        self, key: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None
    ) -> str:
        """A string, optionally one of ``choices``."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, str):
            raise self._err(key, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self._err(key, f"{value!r} is not one of: {', '.join(choices)}")
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        """A boolean."""
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise self._err(key, f"expected true or false, got {value!r}")
        return value

    def integers(self, key: str, default: Any = _MISSING) -> list[int]:
        """A list of integers."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise self._err(key, f"expected a list of integers, got {value!r}")
        return list(value)

    def table(self, key: str, default: Any = _MISSING) -> CardReader:
        """A sub-table, as its own reader (call ``finish`` on it too)."""
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            value = {} if default is None else default
        return CardReader(value, where=f"{self.where} [{key}]", base=self.base)

    def tables(self, key: str) -> list[CardReader]:
        """An array of tables (``[[key]]`` in TOML), as readers."""
        value = self._get(key, [])
        if not isinstance(value, list):
            raise self._err(key, "expected an array of tables ([[...]] in TOML)")
        return [
            CardReader(v, where=f"{self.where} [[{key}]] #{i}", base=self.base)
            for i, v in enumerate(value)
        ]

    def data_file(self, key: str, default: Any = _MISSING) -> DataTable | None:
        """A data table (CSV or NPZ) named by ``key``, its path relative to the card's folder.

        Returns ``default`` (e.g. ``None``) when the key is absent and a default is given.
        Errors name the card table, the key and the file (see :mod:`helixopt.core.datafiles`).
        """
        value = self._get(key, default)
        if value is default and default is not _MISSING:
            return default
        path = resolve_data_path(value, self.base, where=self.where, key=key)
        return read_table(path, where=f"{self.where} {key} = {value!r}")

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        """The value as TOML gave it, for handlers that validate it themselves."""
        return self._get(key, default)

    def finish(self) -> None:
        """Raise if the table holds keys nobody read (typos, unsupported options)."""
        unknown = sorted(set(self._table) - self._used)
        if unknown:
            known = ", ".join(sorted(self._used)) or "none"
            raise ConfigError(f"{self.where}: unknown key(s) {', '.join(unknown)}; known: {known}")


def _flat_numbers(values: Any, err: Callable[[str, str], ConfigError], key: str) -> list[float]:
    arr = np.asarray(values, dtype=object).ravel()
    out = []
    for v in arr:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise err(key, f"values must be numbers, got {v!r}")
        out.append(float(v))
    return out


def load_card(source: str | Path | Mapping[str, Any]) -> Card:
    """Read and check a card's header.

    Parameters
    ----------
    source : str, pathlib.Path or Mapping
        A TOML file path, or an already parsed mapping.

    Returns
    -------
    Card
        The card, with its kind checked against :data:`CARD_KINDS`.

    Raises
    ------
    ConfigError
        The file is missing or not TOML, or ``[card]`` is missing or wrong.
    """
    path: Path | None = None
    if isinstance(source, Mapping):
        data = dict(source)
        where = "<card>"
    else:
        path = Path(source)
        where = str(path)
        if not path.is_file():
            raise ConfigError(f"card {where!r} does not exist (looked in {Path.cwd()})")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{where}: not valid TOML: {exc}") from exc
    if "card" not in data:
        raise ConfigError(f"{where}: missing the [card] table (with kind = ...)")
    head = CardReader(data.pop("card"), where=f"{where} [card]")
    kind = head.string("kind", choices=sorted(CARD_KINDS))
    name = head.string("name", path.stem if path else "card")
    description = head.string("description", "")
    head.finish()
    return Card(kind=kind, name=name, description=description, path=path, data=data)


def describe_settings(
    values: Iterable[tuple[str, Any]],
    *,
    written: Mapping[str, Any],
    units: Mapping[str, tuple[str, str]],
    indent: str = "  ",
    width: int = 24,
) -> list[str]:
    """Settings as text, each in the units the card used: units as written, never bare SI.

    A setting the card wrote is shown exactly as written (``feedback_limit 15 deg (card)``);
    a default is shown in its display unit (``vrft_step 60 deg (default)``).

    Parameters
    ----------
    values : iterable of (name, value)
        The settings, values in SI.
    written : Mapping
        The card's table as TOML gave it (``card.data["study"]``).
    units : Mapping of name -> (dimension, display unit)
        The quantities among the settings (names absent are counts, flags, names, ratios);
        dimension ``""`` puts the unit beside the value as a label (``"px"``).
    indent : str, optional
        Line prefix.
    width : int, optional
        Width of the name column.

    Returns
    -------
    list of str
    """
    out = []
    for name, value in values:
        if name in written:
            text, source = show_written(written[name]), "card"
        elif name in units and units[name][0]:
            text, source = show_quantity(value, *units[name]), "default"
        elif name in units:  # a unit outside UNITS (px, um/px): a label beside the value
            text, source = f"{show_written(value)} {units[name][1]}", "default"
        else:
            text, source = (
                show_written(list(value) if isinstance(value, tuple) else value),
                "default",
            )
        out.append(f"{indent}{name:<{width}} {text}  ({source})")
    return out
