"""Fake ports for fast unit tests of the execution modules (the idea of httpx's MockTransport):
arms that move in a set time, a clock that only moves when told, a blank camera, an estimator
that believes the encoders, and a supervisor whose questions a test answers when it likes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from autonomy.geometry import Array
from autonomy.kinematics import GRASP_OPEN, ArmSide, fk
from autonomy.ports import ArmMode, DetectionDecision, PlanDecision, StereoFrame


class FakeClock:
    """Trial time that passes only by ``sleep``."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0
        self.t += seconds

    def wait_until_still(self, timeout_s: float = 60.0) -> float:
        return 0.0


class FakeArm:
    """An arm whose encoders are the truth, and whose motions take ``seconds_per_waypoint``."""

    def __init__(self, name: ArmSide, T_world_rcm: Array, q: Array, clock: FakeClock, seconds_per_waypoint=0.5):
        self.name, self.T_world_rcm, self.clock = name, T_world_rcm, clock
        self.q = np.asarray(q, dtype=float)
        self.opening = GRASP_OPEN
        self.per_waypoint = seconds_per_waypoint
        self.until = 0.0
        self.target: Array | None = None
        self.followed: list[Array] = []

    def _settle(self) -> None:
        if self.target is not None and self.clock.now() >= self.until:
            self.q, self.target = self.target, None

    def joints(self) -> Array:
        self._settle()
        return self.q.copy()

    def grasp(self) -> float:
        return self.opening

    def calculated_pose(self) -> Array:
        return self.T_world_rcm @ fk(self.joints(), self.name)

    def move(self, q: Array) -> None:
        self.follow(np.asarray(q)[None])

    def follow(self, path: Array, tip_speed_mps: float | None = None) -> None:
        self.followed.append(np.asarray(path))
        self.target = np.asarray(path)[-1].copy()
        self.until = self.clock.now() + self.per_waypoint * len(path)

    def set_grasp(self, closed: bool) -> None:
        self.opening = 0.0 if closed else GRASP_OPEN
        self.until = max(self.until, self.clock.now() + 0.2)

    def is_moving(self) -> bool:
        return self.clock.now() < self.until

    def remaining_s(self) -> float:
        return max(self.until - self.clock.now(), 0.0)


class FakeArmGroup:
    def __init__(self, arms: dict[ArmSide, FakeArm]) -> None:
        self.arms = arms
        self.together: list[dict[ArmSide, Array]] = []

    def follow_together(self, paths: dict[ArmSide, Array], tip_speed_mps: float | None = None) -> None:
        self.together.append(paths)
        for arm, path in paths.items():
            self.arms[arm].follow(path, tip_speed_mps)


class FakeCamera:
    serial = "fake"
    image_size = (64, 48)

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock

    def capture(self) -> StereoFrame:
        self.clock.sleep(0.03)
        blank = np.full((48, 64, 3), 255, np.uint8)
        return StereoFrame(blank, blank.copy(), self.clock.now())


class FakeEstimator:
    """Believes the encoders: the true joints are the encoder joints."""

    def __init__(self, arm: ArmSide, T_world_rcm: Array) -> None:
        self.arm, self.T_world_rcm = arm, T_world_rcm
        self.observed: list[float] = []

    def track(self, q_encoder: Array) -> None:
        return None

    def observe(self, T_detected: Array, q_encoder: Array, t: float) -> None:
        self.observed.append(t)

    def estimate(self, q_encoder: Array) -> Array:
        return self.T_world_rcm @ fk(q_encoder, self.arm)

    def joint_estimate(self, q_encoder: Array) -> Array:
        return np.asarray(q_encoder, dtype=float).copy()

    def command_for(self, q_true: Array, q_seed: Array | None = None, iterations: int = 5) -> Array:
        return np.asarray(q_true, dtype=float).copy()

    def sigma_m(self, q_encoder: Array, t: float) -> float:
        return 0.0

    def reset(self) -> None:
        return None


@dataclass
class FakeQuestion:
    """A question a test answers (``answer``) when it likes."""

    review: object
    answer_with: DetectionDecision | PlanDecision | None = None
    withdrawn: bool = False

    def decision(self):  # type: ignore[no-untyped-def]
        return self.answer_with

    def withdraw(self) -> None:
        self.withdrawn = True

    def answer(self, decision: DetectionDecision | PlanDecision) -> None:
        self.answer_with = decision


@dataclass
class FakeSupervisor:
    """Keeps every question unanswered until the test answers it; arms by ``modes``."""

    asked: list[FakeQuestion] = field(default_factory=list)
    modes: dict[str, ArmMode] = field(default_factory=dict)
    auto_detections: bool = False  # approve detections at once (only plans wait)
    auto_plans: bool = False  # approve plans at once (only detections wait)

    def ask_detections(self, review):  # type: ignore[no-untyped-def]
        q = FakeQuestion(review, DetectionDecision("approve", "auto") if self.auto_detections else None)
        self.asked.append(q)
        return q

    def ask_plan(self, review):  # type: ignore[no-untyped-def]
        q = FakeQuestion(review, PlanDecision("approve", "auto") if self.auto_plans else None)
        self.asked.append(q)
        return q

    def ask_fault(self, review):  # type: ignore[no-untyped-def]
        q = FakeQuestion(review, None)
        self.asked.append(q)
        return q

    def waiting(self) -> list[FakeQuestion]:
        return [q for q in self.asked if q.answer_with is None and not q.withdrawn]

    def arm_mode(self, arm: str) -> ArmMode:
        return self.modes.get(arm, ArmMode())

    def passed_modes(self, arm: str) -> tuple[ArmMode, ...]:
        return ()
