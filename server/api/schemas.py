"""Every request and response body of the REST API, as pydantic models (they make the OpenAPI document)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainSerializer, field_validator, model_validator

from autonomy.harness.labelling import FailureMode

MAX_INT = 2**63 - 1  # SQLite's integers


def _iso_z(d: datetime) -> str:
    """A stored time (UTC, kept naive by SQLite) as ISO 8601 with ``Z``."""
    aware = d.replace(tzinfo=UTC) if d.tzinfo is None else d.astimezone(UTC)
    return aware.isoformat().replace("+00:00", "Z")


UtcTime = Annotated[datetime, PlainSerializer(_iso_z, return_type=str, when_used="json")]


class Body(BaseModel):
    """A request body: no unknown fields, no NaN or infinity anywhere."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


Supervision = Literal["auto", "per-fragment", "confirm-detections", "confirm-plans", "supervised"]
SUPERVISION_HELP = (
    "auto: ask nothing; per-fragment: each fragment's first plan, shown with its detection (approved, the "
    "fragment's later plans pass, as do moves to an arm's safe pose); confirm-detections: every detection set; "
    "confirm-plans: detections and every new plan (replans inside an approved plan's corridor pass); "
    "supervised: detections and every plan"
)


class TrialRequest(Body):
    """A trial to run: arms (1: the left arm alone), fragments, seed, profile, supervision, overrides."""

    arms: Literal[1, 2] = 2
    fragments: int = Field(6, ge=0, le=12)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    profile: Literal["paper", "fast"] = "fast"
    supervision: Supervision = Field("auto", description=SUPERVISION_HELP)
    pace: float | None = Field(
        None, ge=0.05, le=20, description="hold sim time to this multiple of real time (1: real time); none: full speed"
    )
    manual_arms: list[Literal["left", "right"]] = Field(
        default_factory=list,
        description="arms a person drives from the start (both: a human teleoperation trial, the paper's baseline)",
    )

    @field_validator("manual_arms")
    @classmethod
    def _distinct(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError("each arm at most once")
        return v

    @model_validator(mode="after")
    def _arms_in_the_trial(self) -> TrialRequest:
        if self.arms == 1 and "right" in self.manual_arms:
            raise ValueError("a one-arm trial has only the left arm to drive")
        return self

    overrides: list[Annotated[str, Field(max_length=200)]] = Field(
        default_factory=list, max_length=100, description="config overrides, e.g. execution.max_step_m=0.05"
    )

    @field_validator("overrides")
    @classmethod
    def _overrides_apply(cls, v: list[str]) -> list[str]:
        from autonomy.config import profile, with_overrides

        with_overrides(profile("fast"), v)  # raises ValueError with the reason
        return v

    @model_validator(mode="after")
    def _the_trial_can_be_made(self) -> TrialRequest:
        """The whole trial's configuration and its scene, made now: a bad value is a 422 here,
        never a failure after the trial was queued."""
        from autonomy.harness.trial import TrialSpec
        from autonomy.sim.scene_gen import generate_scene

        spec = TrialSpec(self.arms, self.fragments, self.seed, self.profile, tuple(self.overrides))
        try:
            config = spec.config()
            generate_scene(config.sim.scene, spec.seed)
        except (TypeError, KeyError, OverflowError) as e:
            raise ValueError(f"overrides: {e}") from None
        return self


class TrialCreated(BaseModel):
    id: int


class TrialOut(BaseModel):
    """A trial: its request, where it stands, and (once done) the metrics of ``debride trial --json``."""

    id: int
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    created_at: UtcTime
    started_at: UtcTime | None
    finished_at: UtcTime | None
    arms: int
    fragments: int
    seed: int
    profile: str
    supervision: str
    origin: str = Field("api", description="api (the console or a script), cli (debride trial) or experiment")
    pace: float | None = None
    manual_arms: list[str] = []
    overrides: list[str]
    code_version: str
    progress: float = Field(description="fragments removed / fragments")
    metrics: dict[str, Any] | None
    error: str | None
    recording: str | None = Field(None, description="its MCAP beside the database: GET /api/trials/{id}/recording.mcap")
    note: str | None = Field(None, description="its newest note (every note: GET /api/trials/{id}/notes)")
    notes: int = Field(0, description="how many notes it has")
    labels: list[str] = Field([], description="the failure modes people labelled it with, oldest first")


class TrialList(BaseModel):
    trials: list[TrialOut]


class EventOut(BaseModel):
    seq: int
    t: float = Field(description="trial seconds")
    kind: str
    arm: str | None
    payload: dict[str, Any]
    created_at: UtcTime


class EventList(BaseModel):
    trial_id: int
    events: list[EventOut]
    last_seq: int = Field(description="pass as ?after= to get only newer events")


class PendingOut(BaseModel):
    id: int
    kind: Literal["detections", "plan", "fault"]
    arm: str
    t: float = Field(description="trial time it was asked at [s]")
    waited_s: float = Field(description="how long it has waited for a person [s of wall time]")
    created: float = Field(0.0, description="when the trial asked it (Unix time [s])")
    content: dict[str, Any] = Field(
        description="what it is about; with images true, its camera images are at .../pending/{id}/left.jpg and right.jpg"
    )


class RunningPending(BaseModel):
    trial_id: int | None = Field(description="the running trial (null: none)")
    pending: list[PendingOut]
    version: int = Field(description="pass as ?after= to wait for the next change")


class SupervisionChange(Body):
    """A change of a running trial's supervision: its mode, the approval corridor's width, or both."""

    supervision: Supervision | None = Field(None, description=SUPERVISION_HELP)
    corridor_m: float | None = Field(
        None, gt=0, le=0.05, description="how far a replan may stray from an approved plan [m]"
    )


class PendingList(BaseModel):
    trial_id: int
    pending: list[PendingOut]
    version: int = Field(0, description="pass as ?after= to wait for the next change")


class Decision(Body):
    """An answer to a pending item: approve, reject or (detections only) edit. For a fault,
    approve lets the halted arm go on and reject keeps it halted for the rest of the trial."""

    pending_id: int = Field(ge=1, le=MAX_INT)
    action: Literal["approve", "reject", "edit"]
    drop: list[Annotated[int, Field(ge=0, le=10_000)]] = Field(
        default_factory=list, max_length=1000, description="edit: indices of detections that are not fragments"
    )
    add: list[tuple[Annotated[float, Field(ge=-1, le=1)], Annotated[float, Field(ge=-1, le=1)]]] = Field(
        default_factory=list, max_length=100, description="edit: world (x, y) of missed fragments [m]"
    )
    diseased: list[Annotated[int, Field(ge=0, le=10_000)]] = Field(
        default_factory=list, max_length=1000, description="edit: indices of detections that are diseased tissue"
    )
    healthy: list[Annotated[int, Field(ge=0, le=10_000)]] = Field(
        default_factory=list, max_length=1000, description="edit: indices of detections that are healthy tissue"
    )
    note: str = Field("", max_length=500)


class DecisionOut(BaseModel):
    pending_id: int
    kind: str
    action: str


class EstopState(BaseModel):
    """The e-stop, and the queue it pauses: a reset leaves the queue paused until it is resumed."""

    engaged: bool
    by: str
    running_trial: int | None
    queue_paused: bool = False
    paused_why: str = ""
    queued: int = 0


class Message(BaseModel):
    detail: str


class ArmModeBody(Body):
    """Hand an arm to a person (``manual``) or back to autonomy (``auto``)."""

    mode: Literal["auto", "manual"]


class ArmTargetBody(Body):
    """Where a person wants the jaws: tip position in the world [m], jaw angle about z [rad]."""

    position: tuple[float, float, float]
    jaw_angle: float = Field(1.5707963267948966, ge=-3.141592653589793, le=3.141592653589793)
    closed: bool | None = None
    speed_mps: float | None = Field(
        None, gt=0, description="tip-speed cap [m/s], at most the trial's limit; default: that limit"
    )


class SceneReplayBody(Body):
    """A time of a past trial for the 3D scene to draw from its recording."""

    t: float = Field(..., ge=0, le=1e6, description="trial time [s]")


class SceneReplayOut(BaseModel):
    trial_id: int
    t: float | None = Field(description="the drawn snapshot's trial time [s] (the last at or before the one asked)")
    duration_s: float


class LabelIn(Body):
    """A failure mode a person observed (for trials with no sim truth, or to correct it)."""

    mode: FailureMode
    t: float | None = Field(None, ge=0, description="trial seconds, if known")
    arm: Literal["left", "right", ""] = ""
    fragment: int = Field(-1, ge=-1, le=MAX_INT)
    detail: str = Field("", max_length=2000)


class FailureOut(BaseModel):
    id: int
    t: float | None
    arm: str
    mode: str
    fragment: int
    detail: str
    source: str
    by: str
    created_at: UtcTime


class FailureList(BaseModel):
    trial_id: int
    failures: list[FailureOut]


class NoteIn(Body):
    text: str = Field(min_length=1, max_length=10000)


class NoteOut(BaseModel):
    id: int
    by: str
    text: str
    created_at: UtcTime


class NoteList(BaseModel):
    trial_id: int
    notes: list[NoteOut]


class ConsoleInfo(BaseModel):
    """The 3D console: where its scene is (None: not running, or not for this role), snapshots
    drawn, their rate."""

    scene_url: str | None = Field(description="the 3D scene on this server, with a ticket for the caller's role")
    frames: int
    rate_hz: float
    workspace: list[list[float]] = Field(description="x, y, z ranges [m] a manual target may take")
    activity: str = Field("", description="what the robot is busy with before the next trial can start")
    activity_progress: float | None = Field(None, description="the share of it done (0-1), when it says")
    activity_eta_s: float | None = Field(None, description="the wall time it expects to take still [s]")
    replaying: int | None = Field(None, description="the past trial the 3D scene replays (None: live, or nothing)")
    replay_t: float | None = Field(None, description="the trial time [s] of the replay's drawn snapshot")


class JawsBody(Body):
    """Close or open a manual arm's jaws where it is."""

    closed: bool


class WhoAmI(BaseModel):
    role: Literal["operator", "researcher"]
