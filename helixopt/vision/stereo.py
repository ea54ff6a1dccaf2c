"""Two views, one trajectory: track the robot in a top and a side view and fuse them into 3-D.

Each view is tracked by the 2-D tracker (:class:`~helixopt.vision.tracker.RobotTracker`, the
project's blob detection) placing the robot across its axis at the midpoint of the silhouette's
extent (``lateral="extent"``, see below); its positions in the image plane become world
coordinates of the two axes the view shows through its
:class:`~helixopt.vision.camera_calibration.ViewCalibration` (:func:`track_view`). Then
:func:`fuse_views` puts the two tracks on one clock:

1. **Clock.** The fused trajectory has the timestamps of one view (``[cameras] clock``, default
   the top); the other view's track is interpolated linearly onto them, *within the overlap* of
   the two clocks only. Views whose clocks do not overlap are refused
   (:class:`ClockOverlapError`, naming the card's keys).
2. **Gaps.** A frame whose own view did not detect the robot, or whose interpolation would
   bridge a frame of the other view without a detection (or more than 1.5 of its frame
   intervals: frames missing from its timestamps), is a ``"gap"``: its position is NaN, never
   filled in.
3. **Consistency.** Both views see the shared axis. Their disagreement on it is reported for
   every frame; a frame where it exceeds ``shared_tolerance_um`` is ``"rejected"`` (position
   NaN), not averaged. Elsewhere the shared coordinate is the mean of the two views weighted by
   the inverse square of their scales (the finer view counts more).

:func:`track_stereo` does this for two video files and writes the trajectory (plain CSV, header
``t_s,x_um,y_um,z_um,status``) and a JSON manifest beside it, both atomically; :func:`read_track3d`
reads the CSV back.

Accuracy (``tests/vision/test_stereo.py``, ``benchmarks/stereo.py``; TS robot, two 320 × 240
views at 1 µm/px, 30 fps): on a helix about the shared axis 0.8–0.9 µm RMS per axis raw and
1.45 µm in 3-D; with ``tracker_smoothing_hz = 2`` 0.3–1.2 µm per axis, 1.5 µm in 3-D. The
grey-level barycentre the 2-D tracker reports by default gave 1.4–1.7 µm per axis and 2.7 µm
in 3-D raw: an axis tilted out of a view's image plane moves it sideways (the projected helix
bunches its wire on one side of its axis and stretches it on the other), by 2.6 µm at ±0.3 rad
of elevation, while the extent across the axis stays ±(radius + wire) about it
(``tests/three_d/test_stereo_tilt.py``: a held tilted robot is fused within 0.1 µm). A robot
swimming along a view's line of sight is seen end-on there (a ring): the 2-D tracker does not
take it, and the fused frames are gaps.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from os import PathLike
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm.auto import tqdm

from helixopt.core.checks import positive_int
from helixopt.core.datafiles import manifest_path, sha256_file, write_table_atomic
from helixopt.core.exceptions import ConfigError, TimebaseError
from helixopt.core.jsonio import write_json_atomic
from helixopt.vision.camera_calibration import (
    AXES,
    StereoCalibration,
    ViewCalibration,
    load_cameras,
)
from helixopt.vision.frames import VisionError
from helixopt.vision.stereo_tracker import STEREO_LATERAL
from helixopt.vision.tracker import RobotTracker

__all__ = [
    "STEREO_STATUSES",
    "TRACK3D_COLUMNS",
    "ClockOverlapError",
    "StereoTrack",
    "ViewTrack",
    "combine_views",
    "fuse_views",
    "read_track3d",
    "track_stereo",
    "track_view",
]

#: Columns of a written 3-D trajectory (units in the names; status is a string).
TRACK3D_COLUMNS: tuple[str, ...] = ("t_s", "x_um", "y_um", "z_um", "status")
#: Every status of a fused frame: both views agree; they disagree on the shared axis beyond the
#: tolerance; one of them has no detection there.
STEREO_STATUSES: tuple[str, ...] = ("ok", "rejected", "gap")
#: Format tag and version of the manifest.
MANIFEST_FORMAT = "helixopt 3-D trajectory"
MANIFEST_VERSION = 1
#: Slack on clock comparisons, s (frame times are sums of floats).
_CLOCK_EPS = 1e-9
#: The other view is interpolated between two of its frames at most this many (median) frame
#: intervals apart; a longer interval (frames missing from its timestamps) is a gap.
_MAX_SPAN_FRAMES = 1.5


class ClockOverlapError(TimebaseError):
    """The two views' clocks share no instant: their tracks cannot be fused.

    The message names the card and its clock keys (``t0_s``, ``fps``) and both time spans.
    """


@dataclass(frozen=True)
class ViewTrack:
    """One view's track in world coordinates.

    Attributes
    ----------
    view : str
        ``"top"`` or ``"side"``.
    t : ndarray, shape (n,)
        Frame times on the common clock, s (increasing).
    coords : ndarray, shape (n, 2)
        World coordinates (m) of the view's ``u`` and ``v`` axes; NaN without a detection.
    axes : tuple of int
        World axis indices of the two columns of ``coords``.
    found : ndarray of bool, shape (n,)
        The tracker detected the robot (status ``ok``, ``occluded`` or ``edge``).
    status : ndarray of str, shape (n,)
        The 2-D tracker's status per frame.
    um_per_px : float
        The view's scale (weights the shared axis).
    """

    view: str
    t: NDArray[np.float64]
    coords: NDArray[np.float64]
    axes: tuple[int, int]
    found: NDArray[np.bool_]
    status: NDArray[np.str_]
    um_per_px: float

    def __post_init__(self) -> None:
        n = len(self.t)
        if n == 0:
            raise ConfigError(f"the {self.view} view's track is empty: no frame to fuse")
        if self.coords.shape != (n, 2) or self.found.shape != (n,) or self.status.shape != (n,):
            raise ConfigError(
                f"the {self.view} view's track: t, coords, found and status must have one "
                f"length, got {n}, {self.coords.shape}, {self.found.shape}, {self.status.shape}"
            )
        if not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0):
            raise ConfigError(f"the {self.view} view's frame times must be finite and increasing")


@dataclass(frozen=True)
class StereoTrack:
    """The fused 3-D trajectory on one clock.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Times, s (the clock view's frames within the overlap).
    position : ndarray, shape (n, 3)
        ``(x, y, z)``, m; NaN on ``"rejected"`` and ``"gap"`` frames.
    status : ndarray of str, shape (n,)
        One of :data:`STEREO_STATUSES` per frame.
    disagreement : ndarray, shape (n,)
        Clock view minus other view on the shared axis, m (NaN where either has no detection).
    summary : dict
        Counts, overlap, disagreement statistics (see :func:`fuse_views`).
    """

    t: NDArray[np.float64]
    position: NDArray[np.float64]
    status: NDArray[np.str_]
    disagreement: NDArray[np.float64]
    summary: dict[str, Any]


def _tracker_for(cal: ViewCalibration, fps: float, tracker: dict[str, Any] | None) -> RobotTracker:
    opts = dict(tracker or {})
    for key in ("um_per_px", "center", "fps"):
        if key in opts:
            raise ConfigError(
                f"tracker: {key} comes from the camera calibration ({cal.where}), not the "
                "tracker options"
            )
    opts.setdefault("lateral", STEREO_LATERAL)
    return RobotTracker(cal.um_per_px, fps=fps, center=(0.0, 0.0), **opts)


def track_view(
    frames: Iterable[ArrayLike],
    calibration: ViewCalibration,
    *,
    times: ArrayLike | None = None,
    fps: float | None = None,
    tracker: dict[str, Any] | None = None,
    partial: bool = False,
) -> ViewTrack:
    """Track the robot in one view's frames and map it to world coordinates.

    Parameters
    ----------
    frames : iterable of array_like
        The view's frames, as :meth:`RobotTracker.update` accepts them.
    calibration : ViewCalibration
        The view's scale, axes, offset and clock.
    times : array_like, optional
        Frame times on the common clock, s (default: ``t0_s + k / fps`` of the calibration).
    fps : float, optional
        Frame rate when the calibration states none (e.g. the video file's), 1/s.
    tracker : dict, optional
        Further :class:`RobotTracker` options (geometry, ``smoothing``, ...).
    partial : bool
        The frames are the first part of the view's video only (fewer frames than the
        calibration's ``timestamps`` are then accepted).

    Returns
    -------
    ViewTrack
        The view's track.
    """
    frames = list(frames)
    n = len(frames)
    if n == 0:
        raise ConfigError(f"{calibration.where}: no frames to track")
    if times is None:
        t = calibration.frame_times(n, fps, allow_fewer=partial)
    else:
        t = np.asarray(times, dtype=float)
        if t.shape != (n,):
            raise ConfigError(f"times must have one entry per frame ({n}), got shape {t.shape}")
    # the tracker's frame rate sizes its gate and filter step: the card's, else the frames'
    rate = calibration.fps or (1.0 / float(np.median(np.diff(t))) if n > 1 else (fps or 30.0))
    trk = _tracker_for(calibration, rate, tracker)
    ab = np.full((n, 2), np.nan)
    found = np.zeros(n, bool)
    status = np.empty(n, dtype="<U9")
    shape = np.shape(frames[0])[:2]
    for k, f in enumerate(frames):
        if np.shape(f)[:2] != shape:
            raise ConfigError(
                f"{calibration.where}: frame {k} is {np.shape(f)[:2]} px, frame 0 {shape}: one "
                "view's frames must share one size (the offset refers to the image centre)"
            )
        m = trk.update(f, float(t[k]))
        status[k] = m.status
        if m.found:
            ab[k] = (m.x, m.y)
            found[k] = True
    h, w = shape
    cu, cv_ = calibration.plane_to_world(ab[:, 0], ab[:, 1], w, h)
    return ViewTrack(
        view=calibration.name,
        t=t,
        coords=np.column_stack([cu, cv_]),
        axes=calibration.axes,
        found=found,
        status=status,
        um_per_px=calibration.um_per_px,
    )


def _clock_error(ref: ViewTrack, oth: ViewTrack, cameras: StereoCalibration) -> ClockOverlapError:
    def span(v: ViewTrack) -> str:
        return f"{v.view} {v.t[0]:.6g} s … {v.t[-1]:.6g} s ({len(v.t)} frames)"

    keys = "; ".join(f"{cameras.view(v).where} t0_s, fps" for v in ("top", "side"))
    return ClockOverlapError(
        f"the two views' clocks do not overlap: {span(ref)}, {span(oth)}; check {keys} (frame k "
        "of a view is at t0_s + k / fps on the common clock) and that both videos film the same "
        "run"
    )


def _interpolate(
    oth: ViewTrack, t: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The other view's coordinates at ``t`` (linear), and whether they rest on detections."""
    to = oth.t
    j = np.clip(np.searchsorted(to, t, side="right") - 1, 0, len(to) - 1)
    j1 = np.minimum(j + 1, len(to) - 1)
    span = to[j1] - to[j]
    w = np.where(span > 0, (t - to[j]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    on_j = np.abs(t - to[j]) <= _CLOCK_EPS
    on_j1 = np.abs(t - to[j1]) <= _CLOCK_EPS
    # between two frames: both detected, and no longer apart than a frame and a half (a dropped
    # frame in an explicit timestamp list is a gap, not bridged)
    step = float(np.median(np.diff(to))) if len(to) > 1 else 0.0
    between = oth.found[j] & oth.found[j1] & (span <= _MAX_SPAN_FRAMES * step + _CLOCK_EPS)
    ok = np.where(on_j, oth.found[j], np.where(on_j1, oth.found[j1], between))
    cj, cj1 = oth.coords[j], oth.coords[j1]
    val = np.where(on_j[:, None], cj, np.where(on_j1[:, None], cj1, cj + w[:, None] * (cj1 - cj)))
    return val, ok


def _stats(d: NDArray[np.float64]) -> dict[str, float | None]:
    d = d[np.isfinite(d)] * 1e6
    if d.size == 0:
        return {"median_um": None, "rms_um": None, "max_abs_um": None}
    return {
        "median_um": float(np.median(d)),
        "rms_um": float(np.sqrt(np.mean(d**2))),
        "max_abs_um": float(np.max(np.abs(d))),
    }


def combine_views(
    ref: NDArray[np.float64],
    ref_axes: tuple[int, int],
    ref_um_per_px: float,
    oth: NDArray[np.float64],
    oth_axes: tuple[int, int],
    oth_um_per_px: float,
    both: NDArray[np.bool_],
    cameras: StereoCalibration,
) -> tuple[NDArray[np.float64], NDArray[np.str_], NDArray[np.float64]]:
    """Positions, statuses and shared-axis disagreements of views already on one clock.

    Parameters
    ----------
    ref, oth : ndarray, shape (n, 2)
        The two views' world coordinates (m) of their axes ``ref_axes`` and ``oth_axes``.
    ref_um_per_px, oth_um_per_px : float
        Their scales (the shared axis is weighted by the inverse squares).
    both : ndarray of bool, shape (n,)
        Both views detected the robot at that instant.
    cameras : StereoCalibration
        Shared axis and tolerance.

    Returns
    -------
    tuple of ndarray
        ``position`` (n, 3) m (NaN unless ``"ok"``), ``status`` (n,) and ``disagreement``
        (n,) m, reference minus other on the shared axis (NaN unless both detected).
    """
    pos = np.full((len(both), 3), np.nan)
    for col, ax in enumerate(ref_axes):
        pos[:, ax] = ref[:, col]
    for col, ax in enumerate(oth_axes):
        if ax != cameras.shared_axis:
            pos[:, ax] = oth[:, col]
    sa = cameras.shared_axis
    r_sh = ref[:, list(ref_axes).index(sa)]
    o_sh = oth[:, list(oth_axes).index(sa)]
    disagree = np.where(both, r_sh - o_sh, np.nan)
    wr, wo = 1.0 / ref_um_per_px**2, 1.0 / oth_um_per_px**2
    pos[:, sa] = (wr * r_sh + wo * o_sh) / (wr + wo)
    tol = cameras.shared_tolerance_um * 1e-6
    rejected = both & (np.abs(np.nan_to_num(disagree)) > tol)
    status = np.where(both, "ok", "gap").astype("<U9")
    status[rejected] = "rejected"
    pos[status != "ok"] = np.nan
    return pos, status, disagree


def fuse_views(top: ViewTrack, side: ViewTrack, cameras: StereoCalibration) -> StereoTrack:
    """Fuse a top and a side track into ``(x, y, z)`` on one clock (see the module docstring).

    Parameters
    ----------
    top, side : ViewTrack
        The two views' tracks (from :func:`track_view`).
    cameras : StereoCalibration
        The calibration they were tracked with (clock view, shared axis, tolerance).

    Returns
    -------
    StereoTrack
        The fused trajectory. ``summary`` holds ``frames``, ``status_counts``, ``ok_fraction``,
        ``clock``, ``shared_axis``, ``shared_tolerance_um``, ``overlap_s`` (start, end),
        ``dropped_outside_overlap`` (frames of each view outside it), ``disagreement`` (median,
        RMS and largest absolute value over the frames both views detected, µm) and
        ``rejected_frames`` (the first indices of rejected rows).

    Raises
    ------
    ClockOverlapError
        If the two clocks share no instant.
    ConfigError
        If a track does not match its calibration (view axes).
    """
    for trk, cal in ((top, cameras.top), (side, cameras.side)):
        if tuple(trk.axes) != tuple(cal.axes):
            raise ConfigError(
                f"the {trk.view} track shows axes {[AXES[i] for i in trk.axes]}, but "
                f"{cal.where} says u = {cal.u_axis}, v = {cal.v_axis}"
            )
    ref, oth = (top, side) if cameras.clock == "top" else (side, top)
    lo, hi = max(ref.t[0], oth.t[0]), min(ref.t[-1], oth.t[-1])
    keep = (ref.t >= lo - _CLOCK_EPS) & (ref.t <= hi + _CLOCK_EPS)
    if lo > hi + _CLOCK_EPS or not keep.any():
        raise _clock_error(ref, oth, cameras)
    t = ref.t[keep]
    rc, rfound = ref.coords[keep], ref.found[keep]
    oc, ofound = _interpolate(oth, t)
    both = rfound & ofound
    pos, status, disagree = combine_views(
        rc, ref.axes, ref.um_per_px, oc, oth.axes, oth.um_per_px, both, cameras
    )
    rejected = status == "rejected"
    sa = cameras.shared_axis
    counts = {s: int(np.sum(status == s)) for s in STEREO_STATUSES}
    summary = {
        "frames": len(t),
        "status_counts": counts,
        "ok_fraction": counts["ok"] / len(t),
        "clock": cameras.clock,
        "shared_axis": AXES[sa],
        "shared_tolerance_um": cameras.shared_tolerance_um,
        "overlap_s": [float(lo), float(hi)],
        "dropped_outside_overlap": {
            ref.view: int(np.sum(~keep)),
            oth.view: int(np.sum((oth.t < lo - _CLOCK_EPS) | (oth.t > hi + _CLOCK_EPS))),
        },
        "disagreement": _stats(disagree),
        "rejected_frames": np.flatnonzero(rejected)[:20].tolist(),
    }
    return StereoTrack(t=t, position=pos, status=status, disagreement=disagree, summary=summary)


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def _columns(track: StereoTrack) -> dict[str, np.ndarray]:
    um = track.position * 1e6
    cols = {"t_s": track.t, "x_um": um[:, 0], "y_um": um[:, 1], "z_um": um[:, 2]}
    cols["status"] = np.asarray(track.status).astype(str)
    assert tuple(cols) == TRACK3D_COLUMNS
    return cols


def read_track3d(path: str | PathLike) -> dict[str, NDArray]:
    """Read a 3-D trajectory written by :func:`track_stereo`.

    Parameters
    ----------
    path : str or path-like
        The ``.csv`` file.

    Returns
    -------
    dict of str to ndarray
        The columns of :data:`TRACK3D_COLUMNS` (positions in µm, NaN where not ``"ok"``).

    Raises
    ------
    VisionError
        If the file is missing, lacks a column, or holds a bad cell (the line is named).
    """
    p = Path(path)
    if not p.is_file():
        raise VisionError(f"no trajectory file at {p}")
    with p.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or tuple(rows[0]) != TRACK3D_COLUMNS:
        raise VisionError(f"{p}: the header must be {','.join(TRACK3D_COLUMNS)}")
    cols: dict[str, list] = {c: [] for c in TRACK3D_COLUMNS}
    for line, r in enumerate(rows[1:], start=2):
        if len(r) != len(TRACK3D_COLUMNS) or r[4] not in STEREO_STATUSES:
            raise VisionError(f"{p}: line {line}: expected 4 numbers and a status, got {r!r}")
        try:
            vals = [float(v) for v in r[:4]]
        except ValueError as exc:
            raise VisionError(f"{p}: line {line}: {exc}") from None
        for c, v in zip(TRACK3D_COLUMNS, [*vals, r[4]], strict=True):
            cols[c].append(v)
    out: dict[str, NDArray] = {c: np.array(cols[c], dtype=float) for c in TRACK3D_COLUMNS[:4]}
    out["status"] = np.array(cols["status"], dtype="<U9")
    return out


def _read_video(
    path: Path, max_frames: int | None, progress: bool
) -> tuple[list[NDArray[np.uint8]], float | None, str | None]:
    """Decode a video: its frames, its stated rate (or None) and why it stopped early."""
    if not path.is_file():
        raise VisionError(f"no video file at {path}")
    cap = cv2.VideoCapture(str(path))
    frames: list[NDArray[np.uint8]] = []
    error = None
    try:
        if not cap.isOpened():
            raise VisionError(
                f"OpenCV cannot open {path} as a video (corrupt or unsupported format); "
                "re-encode it, e.g. ffmpeg -i in -c:v mjpeg out.avi"
            )
        rate = cap.get(cv2.CAP_PROP_FPS)
        expected = int(max(0, cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0))
        with tqdm(
            total=expected or None, disable=not progress, unit="frame", desc=path.name
        ) as bar:
            while max_frames is None or len(frames) < max_frames:
                try:
                    ok, frame = cap.read()
                except cv2.error as exc:
                    error = f"decoding stopped at frame {len(frames)}: {exc}"
                    break
                if not ok or frame is None:
                    if expected and len(frames) < expected and max_frames is None:
                        error = f"decoding stopped at frame {len(frames)} of {expected}"
                    break
                frames.append(np.asarray(frame, dtype=np.uint8))
                bar.update(1)
    finally:
        cap.release()
    if not frames:
        raise VisionError(f"{path} holds no decodable frame" + (f" ({error})" if error else ""))
    if error:
        warnings.warn(f"{path}: {error}; fusing the frames before it", RuntimeWarning, stacklevel=3)
    return frames, (float(rate) if math.isfinite(rate) and rate > 0 else None), error


def track_stereo(
    top: str | PathLike,
    side: str | PathLike,
    *,
    cameras: str | PathLike | StereoCalibration,
    out: str | PathLike,
    progress: bool = True,
    max_frames: int | None = None,
    tracker: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Track a robot in a top and a side video, fuse the views and write the 3-D trajectory.

    Parameters
    ----------
    top, side : str or path-like
        The two videos (any format OpenCV reads).
    cameras : str, path-like or StereoCalibration
        A TOML file with a ``[cameras]`` table (see
        :mod:`helixopt.vision.camera_calibration`), or the calibration itself.
    out : str or path-like
        The trajectory, a ``.csv`` file: ``t_s,x_um,y_um,z_um,status`` (NaN positions on
        ``rejected`` and ``gap`` rows). The manifest goes beside it (:func:`manifest_path`).
    progress : bool
        Show tqdm progress bars on stderr.
    max_frames : int, optional
        Read at most this many frames of each video.
    tracker : dict, optional
        Further :class:`RobotTracker` options for both views (its ``smoothing`` overrides the
        card's ``tracker_smoothing_hz``).

    Returns
    -------
    dict
        The manifest: inputs (videos with their SHA-256, the calibration), the fused
        summary (see :func:`fuse_views`), each view's tracker status counts, the written files.

    Raises
    ------
    ConfigError
        A bad camera card (naming the file and key), or output suffix.
    ClockOverlapError
        If the two views' clocks do not overlap.
    VisionError
        If a video is missing, unreadable or empty.
    """
    out_p = Path(out)
    if out_p.suffix.lower() != ".csv":
        raise ConfigError(f"out must end in .csv (a 3-D trajectory), got {out_p.name!r}")
    if not out_p.parent.is_dir():
        raise ConfigError(f"out: its folder {out_p.parent} does not exist")
    if max_frames is not None:
        max_frames = positive_int(max_frames, "max_frames")
    cal = cameras if isinstance(cameras, StereoCalibration) else load_cameras(cameras)
    opts = dict(tracker or {})
    if cal.tracker_smoothing_hz is not None:
        opts.setdefault("smoothing", cal.tracker_smoothing_hz)
    tracks, videos = {}, {}
    for name, src in (("top", Path(top)), ("side", Path(side))):
        view = cal.view(name)
        frames, file_fps, error = _read_video(src, max_frames, progress)
        if view.fps is None and view.timestamps is None and file_fps is None:
            raise ConfigError(
                f"{view.where}: fps: {src} does not state its frame rate; add fps = ... to the card"
            )
        partial = max_frames is not None or error is not None
        tracks[name] = track_view(frames, view, fps=file_fps, tracker=opts, partial=partial)
        st = tracks[name].status
        videos[name] = {
            "path": str(src),
            "sha256": sha256_file(src),
            "frames": len(frames),
            "fps": view.fps if view.fps is not None else file_fps,
            "timestamps": view.timestamps_source,
            "complete": error is None,
            "error": error,
            "tracker_status_counts": {s: int(np.sum(st == s)) for s in np.unique(st)},
        }
    fused = fuse_views(tracks["top"], tracks["side"], cal)
    man_p = manifest_path(out_p)
    written = write_table_atomic(out_p, _columns(fused))  # the plain CSV first, then its manifest
    manifest = {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "trajectory": {
            "path": out_p.name,
            "sha256": sha256_file(written),
            "columns": list(TRACK3D_COLUMNS),
            "statuses": list(STEREO_STATUSES),
        },
        "videos": videos,
        "cameras": cal.describe(),
        **fused.summary,
        "out": [str(out_p), str(man_p)],
    }
    write_json_atomic(man_p, manifest)
    return manifest
