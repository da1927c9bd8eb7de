"""Typed snapshots of a trial followed live: what a console draws, sent across processes.

Plain frozen dataclasses of numbers, arrays and bytes (cheap to pickle): the static scene once,
then a :class:`Snapshot` of belief beside truth at each tick, and :class:`TrialEnded` at the end.
Segments are (4, 2, 3) arrays (shaft, wrist, two jaws; each from a to b) in the world [m].
"""

from __future__ import annotations

from dataclasses import dataclass

from autonomy.geometry import Array
from autonomy.kinematics import ArmSide
from autonomy.scene import Receptacle
from autonomy.surface import HeightField


@dataclass(frozen=True)
class StaticScene:
    """What does not move: the worksurface (x0, x1, y0, y1) [m], the receptacle, the working arms,
    and a cavity's relief (None: the flat worksurface)."""

    worksurface: tuple[float, float, float, float]
    receptacle: Receptacle
    arms: tuple[ArmSide, ...]
    surface: HeightField | None = None


@dataclass(frozen=True)
class ArmSnapshot:
    """One arm: its true segments (the ghost) and, for a working arm, the believed ones, its
    mode, the believed jaw tip, the last plan's tip path (P, 3) and the step under way (S, 3)."""

    true: Array
    est: Array | None = None
    mode: str = "auto"
    tip: tuple[float, float, float] | None = None
    plan: Array | None = None
    step: Array | None = None


@dataclass(frozen=True)
class FragmentSnapshot:
    """A true fragment: its id, centre (x, y, z) [m], status, outline (N, 2) in world x-y [m] and
    tissue (``diseased`` or ``healthy``)."""

    id: int
    xyz: tuple[float, float, float]
    status: str
    outline: Array
    tissue: str = "diseased"


@dataclass(frozen=True)
class DetectionSnapshot:
    """A detected fragment: centroid (x, y, z) and outline (N, 2) in world x-y [m]."""

    centroid: tuple[float, float, float]
    outline: Array


@dataclass(frozen=True)
class CameraImages:
    """Both camera images of a look as JPEG bytes, exposed at t [s]."""

    left: bytes
    right: bytes
    t: float


@dataclass(frozen=True)
class Snapshot:
    """Belief and truth at sim time t [s]; the detections and stereo points (N, 3) of the last
    look (exposed at ``look_t``), and its images when they are new since the last snapshot."""

    t: float
    arms: dict[ArmSide, ArmSnapshot]
    fragments_true: tuple[FragmentSnapshot, ...]
    detections: tuple[DetectionSnapshot, ...] | None = None
    cloud: Array | None = None
    images: CameraImages | None = None
    look_t: float | None = None  # when the last look's frame was exposed [s] (None: no look yet)


@dataclass(frozen=True)
class TrialEnded:
    """The trial is over: ``done``, ``failed``, ``cancelled`` (or ``gone``)."""

    status: str


LiveMessage = StaticScene | Snapshot | TrialEnded
