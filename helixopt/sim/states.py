"""What the simulated plant reports: its state, its status events and sampled trajectories.

:class:`PlantState` is what a perfect tracker would see at one instant, :class:`PlantEvent` a
change of status, :class:`PlantTrace` the states sampled over a run (SI units throughout).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["PlantEvent", "PlantState", "PlantTrace"]


@dataclass(frozen=True)
class PlantState:
    """What a perfect tracker would see at time ``t`` (all measurable).

    Attributes
    ----------
    t : float
        Time, s.
    x, y : float
        Position of the robot's centre, m (dish centre at the origin).
    heading : float
        Angle of the robot's axis, oriented along its current swim direction, rad in (−π, π].
    motion_heading : float
        Direction of the recent velocity (≈ 20 ms average), rad.
    phase : float
        Body rotation phase about the axis, rad (for rendering).
    speed : float
        Recent speed, m/s.
    stepped_out : bool
        The field rotates faster than the robot can follow (phase slip).
    in_dish : bool
        False while the robot is pressed against the dish wall (it left the workspace).
    stuck : bool
        The robot is trapped by a sticky impurity.
    """

    t: float
    x: float
    y: float
    heading: float
    motion_heading: float
    phase: float
    speed: float
    stepped_out: bool
    in_dish: bool
    stuck: bool


@dataclass(frozen=True)
class PlantEvent:
    """A change of status: ``kind`` in {"stepped_out", "resynchronised", "wall_contact",
    "back_in_dish", "stuck", "released"} at time ``t`` (s), position ``x, y`` (m)."""

    t: float
    kind: str
    x: float
    y: float


@dataclass(frozen=True, eq=False)
class PlantTrace:
    """Samples of the plant state over one :meth:`Plant.simulate` call (arrays, SI units).

    Attributes
    ----------
    t, x, y, heading, motion_heading, phase, speed : ndarray (n,)
        As in :class:`PlantState`.
    stepped_out, in_dish, stuck : ndarray of bool (n,)
        Status flags.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    heading: NDArray[np.float64]
    motion_heading: NDArray[np.float64]
    phase: NDArray[np.float64]
    speed: NDArray[np.float64]
    stepped_out: NDArray[np.bool_]
    in_dish: NDArray[np.bool_]
    stuck: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.t.shape[0])
