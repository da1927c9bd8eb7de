"""Planning benchmark: a seeded suite of two-arm debridement motions, every plan checked independently.

    debride bench planning [--seed S] [--n N] [--json]

The suite cycles through four kinds of problem: both jaws descending onto adjacent fragments;
the arms crossing over towards opposite halves of the receptacle; targets at the edge of the
reachable workspace; starts just above the worksurface. Obstacles are the worksurface, the
receptacle's walls and the fragments not being grasped. Each problem is planned centralized
(12 DOF) and decentralized, on one core. Every successful plan is then checked by code that
shares nothing with the planner: python-fcl continuous collision (linear motion model) between
the capsules of ``autonomy.kinematics`` at 8 sub-steps per waypoint interval, inflated by the
margin, plus the worksurface at those sub-steps, the joint limits and the targets.
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import fcl
import numpy as np

from autonomy.config import PlanningConfig, SimConfig
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import ARMS, GRASP_OPEN, Capsule, JointLimits, capsules, fk, reach_grasp
from autonomy.planning.arm_model import ArmGeometry
from autonomy.planning.collision import Box
from autonomy.planning.planner import Mode, plan
from autonomy.planning.problem import ArmTask
from autonomy.scene import Scene, generate_scene, nominal_mount
from autonomy.sim.contact import _fcl_capsule
from bench.common import finish, parser, say

KINDS = ("adjacent", "crossing", "edge", "surface")
CAMERA = np.array([0.0, 0.0, 0.29])
SUBSTEPS = 8
TARGETS = {"success_rate": 0.995, "violations": 0, "median_ms": 20.0, "p95_ms": 60.0}


def obstacles(scene: Scene, margin: float = 0.0) -> list[Box]:
    """The receptacle's walls and every fragment (its bounding box, oriented by its yaw) as boxes."""
    out = [Box(f"wall{i}", c, np.eye(3), s / 2 + margin) for i, (c, s) in enumerate(scene.receptacle.walls())]
    for f in scene.fragments:
        lo, hi = f.outline.min(axis=0), f.outline.max(axis=0)
        c, s = np.cos(f.yaw), np.sin(f.yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        mid = (lo + hi) / 2
        centre = np.array([f.x, f.y, 0.0]) + R @ np.array([mid[0], mid[1], f.height / 2])
        out.append(Box(f"fragment{f.id}", centre, R, np.array([*(hi - lo) / 2, f.height / 2]) + margin))
    return out


def _grasp(arm: str, T_rcm: Array, x: float, y: float, z: float, rng: np.random.Generator) -> tuple[Array, Array] | None:
    return reach_grasp(arm, T_rcm, x, y, rng.uniform(0.0, np.pi), z)  # type: ignore[arg-type]


def make_problem(kind: str, seed: int) -> tuple[list[ArmTask], list[Box]] | None:
    """One problem of a kind, or None when this seed's draw is unreachable or conflicting."""
    rng = np.random.default_rng([seed, 53])
    config = SimConfig()
    scene = generate_scene(config.scene, seed)
    mounts = {arm: nominal_mount(config.rig, arm) for arm in ARMS}
    frags = sorted(scene.fragments, key=lambda f: f.x)
    starts, goals, ignore = {}, {}, {}
    if kind == "adjacent":
        # The two closest fragments of a packed layout, one per arm, each arm from its own side.
        packed = generate_scene(replace(config.scene, layout="packed"), seed)
        fs = packed.fragments
        scene = packed
        pairs = [(np.hypot(a.x - b.x, a.y - b.y), a, b) for i, a in enumerate(fs) for b in fs[i + 1 :]]
        _, fa, fb = min(pairs, key=lambda t: t[0])
        fl, fr = (fa, fb) if fa.x <= fb.x else (fb, fa)
        for arm, f in (("left", fl), ("right", fr)):
            sx = f.x + (-1 if arm == "left" else 1) * rng.uniform(0.02, 0.05)
            starts[arm] = (sx, f.y + rng.uniform(-0.02, 0.02), rng.uniform(0.02, 0.04))
            goals[arm] = (f.x, f.y, f.height + 0.004)  # open jaws just over the fragment
            ignore[arm] = frozenset({f"fragment{f.id}"})
    elif kind == "crossing":
        rc = scene.receptacle.centre
        for arm, f in (("left", frags[0]), ("right", frags[-1])):
            starts[arm] = (f.x, f.y, rng.uniform(0.008, 0.02))
            side = 1.0 if arm == "left" else -1.0  # the far half of the receptacle
            goals[arm] = (rc[0] + side * rng.uniform(0.01, 0.035), rc[1] + rng.uniform(-0.02, 0.02), 0.03)
            ignore[arm] = frozenset({f"fragment{f.id}"})
    elif kind == "edge":
        for arm in ARMS:
            side = -1.0 if arm == "left" else 1.0
            starts[arm] = (side * rng.uniform(0.01, 0.03), rng.uniform(0.0, 0.03), rng.uniform(0.015, 0.03))
            goals[arm] = (side * rng.uniform(0.05, 0.075), rng.uniform(-0.03, 0.07), rng.uniform(0.004, 0.02))
    else:  # surface
        for arm, f in (("left", frags[0]), ("right", frags[-1])):
            starts[arm] = (f.x, f.y, 0.0035)  # jaws open around a fragment, 2 mm over the surface
            goals[arm] = (rng.uniform(-0.05, 0.05), rng.uniform(-0.01, 0.05), rng.uniform(0.01, 0.03))
            ignore[arm] = frozenset({f"fragment{f.id}"})
    tasks = []
    boxes = obstacles(scene)
    for arm in ARMS:
        s = _grasp(arm, mounts[arm], *starts[arm], rng)
        g = _grasp(arm, mounts[arm], *goals[arm], rng)
        if s is None or g is None:
            return None
        task = ArmTask(ArmGeometry(arm, mounts[arm], GRASP_OPEN), s[1], g[0], ignore=ignore.get(arm, frozenset()))  # type: ignore[arg-type]
        if not (_clear_of(task, s[1], boxes) and _clear_of(task, g[1], boxes)):
            return None
        tasks.append(task)
    return tasks, boxes


def _clear_of(task: ArmTask, q: Array, boxes: list[Box], margin: float = 0.0012) -> bool:
    """A configuration keeps the margin from the surface and every box the arm may not touch (fcl)."""
    caps = _caps(task, q)
    if min(min(c.a[2], c.b[2]) - c.radius for c in caps) < margin:
        return False
    req = fcl.DistanceRequest()
    for b in boxes:
        if b.name in task.ignore:
            continue
        box = fcl.CollisionObject(fcl.Box(*(2 * b.half)), fcl.Transform(b.R, b.centre))
        for c in caps:
            if fcl.distance(_fcl(c, 0.0), box, req, fcl.DistanceResult()) < margin:
                return False
    return True


def _caps(task: ArmTask, q: Array) -> list[Capsule]:
    return capsules(task.geometry.T_world_rcm, q, task.geometry.arm, task.geometry.grasp)


def _fcl(c: Capsule, inflate: float) -> fcl.CollisionObject:
    return _fcl_capsule(Capsule(c.name, c.a, c.b, c.radius + inflate))


def _transform(obj: fcl.CollisionObject) -> fcl.Transform:
    return fcl.Transform(obj.getRotation(), obj.getTranslation())


def independent_check(
    tasks: list[ArmTask], paths: dict[str, Array], boxes: list[Box], cfg: PlanningConfig
) -> list[str]:
    """What is wrong with a plan under a check that shares nothing with the planner (empty: fine).

    The shaft capsule changes length with insertion; over each sub-step it is taken at its
    longer length, anchored at the wrist (conservative).
    """
    problems: list[str] = []
    limits = JointLimits()
    m = cfg.safety_margin_m
    request = fcl.ContinuousCollisionRequest(ccd_motion_type=fcl.CCDMotionType.CCDM_LINEAR)
    for task in tasks:
        X = paths[task.geometry.arm]
        for q in X:
            bad = limits.violations(q, tol=1e-6)
            if bad:
                problems.append(f"{task.geometry.arm} outside joint limits: {bad[0]}")
        if task.target is not None:
            dp, dr = pose_error(task.geometry.T_world_rcm @ fk(X[-1], task.geometry.arm), task.target)
            if dp > cfg.position_tol_m * 1.01 or np.degrees(dr) > cfg.rotation_tol_deg * 1.01:
                problems.append(f"{task.geometry.arm} misses its target by {dp * 1e3:.2f} mm, {np.degrees(dr):.2f} deg")
    T = len(paths[tasks[0].geometry.arm])
    statics = {
        b.name: fcl.CollisionObject(fcl.Box(*(2 * b.half)), fcl.Transform(b.R, b.centre)) for b in boxes
    }
    for i in range(T - 1):
        for k in range(SUBSTEPS):
            t0, t1 = k / SUBSTEPS, (k + 1) / SUBSTEPS
            caps0, caps1 = [], []
            for task in tasks:
                X = paths[task.geometry.arm]
                qa, qb = X[i] + t0 * (X[i + 1] - X[i]), X[i] + t1 * (X[i + 1] - X[i])
                ca, cb = _caps(task, qa), _caps(task, qb)
                # Shaft: the longer of the two, anchored at the wrist.
                for c in (ca, cb):
                    L = max(np.linalg.norm(ca[0].b - ca[0].a), np.linalg.norm(cb[0].b - cb[0].a))
                    u = (c[0].b - c[0].a) / np.linalg.norm(c[0].b - c[0].a)
                    c[0] = Capsule(c[0].name, c[0].b - L * u, c[0].b, c[0].radius)
                caps0.append(ca)
                caps1.append(cb)
                for c in cb:
                    lowest = min(c.a[2], c.b[2]) - c.radius
                    if lowest < m - 1e-9 and not (i == T - 2 and k == SUBSTEPS - 1):
                        problems.append(f"{c.name} {lowest * 1e3:.2f} mm over the worksurface")
            # Arm against arm, both moving.
            if len(tasks) == 2:
                for ca0, cb0 in zip(caps0[0], caps1[0]):
                    for ca1, cb1 in zip(caps0[1], caps1[1]):
                        if _far(ca0, cb0, ca1, cb1, m):
                            continue
                        o0, o1 = _fcl(ca0, m / 2), _fcl(ca1, m / 2)
                        res = fcl.ContinuousCollisionResult()
                        fcl.continuousCollide(
                            o0, _transform(_fcl(cb0, m / 2)), o1, _transform(_fcl(cb1, m / 2)), request, res
                        )
                        if res.is_collide:
                            problems.append(f"{ca0.name} within the margin of {ca1.name} (interval {i})")
            for task, c0s, c1s in zip(tasks, caps0, caps1):
                for ca, cb in zip(c0s, c1s):
                    for name, obj in statics.items():
                        if name in task.ignore:
                            continue
                        o = _fcl(ca, m)
                        res = fcl.ContinuousCollisionResult()
                        fcl.continuousCollide(o, _transform(_fcl(cb, m)), obj, _transform(obj), request, res)
                        if res.is_collide:
                            problems.append(f"{ca.name} within the margin of {name} (interval {i})")
    return sorted(set(problems))


def _far(a0: Capsule, b0: Capsule, a1: Capsule, b1: Capsule, m: float) -> bool:
    """Bounding spheres of the two swept capsules are apart by more than the margin."""
    pts0 = np.array([a0.a, a0.b, b0.a, b0.b])
    pts1 = np.array([a1.a, a1.b, b1.a, b1.b])
    c0, c1 = pts0.mean(axis=0), pts1.mean(axis=0)
    r0 = np.linalg.norm(pts0 - c0, axis=1).max() + a0.radius
    r1 = np.linalg.norm(pts1 - c1, axis=1).max() + a1.radius
    return bool(np.linalg.norm(c0 - c1) - r0 - r1 > m + 1e-3)


def run(seed: int = 0, n: int = 200) -> dict[str, object]:
    cv2.setNumThreads(1)
    cfg = PlanningConfig()
    out: dict[str, object] = {"seed": seed, "problems": n}
    suite = []
    k = 0
    while len(suite) < n:
        kind = KINDS[len(suite) % len(KINDS)]
        p = make_problem(kind, seed * 100000 + k)
        k += 1
        if p is not None and _goals_apart(p[0], cfg):
            suite.append((kind, *p))
    for mode in ("centralized", "decentralized"):
        say(f"planning {n} problems, {mode}")
        ms, its, clear = [], [], []
        ok = violations = 0
        failures: dict[str, int] = {}
        by_kind: dict[str, list[int]] = {kk: [0, 0] for kk in KINDS}
        for idx, (kind, tasks, boxes) in enumerate(suite):
            t0 = time.perf_counter()
            result = plan(tasks, boxes, cfg, CAMERA, mode=mode)  # type: ignore[arg-type]
            ms.append((time.perf_counter() - t0) * 1e3)
            by_kind[kind][1] += 1
            if result.ok:
                ok += 1
                by_kind[kind][0] += 1
                its.append(result.iterations)
                clear.append(result.min_clearance_m)
                if independent_check(tasks, result.paths, boxes, cfg):
                    violations += 1
            else:
                key = result.status + ": " + result.reason.split(" (")[0].split(":")[0]
                failures[key] = failures.get(key, 0) + 1
            if (idx + 1) % 50 == 0:
                say(f"  {idx + 1}/{n}")
        figures = {
            "success_rate": ok / n,
            "violations": violations,
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "iterations_median": float(np.median(its)) if its else float("nan"),
            "min_clearance_m": float(np.min(clear)) if clear else float("nan"),
            "by_kind": {kk: v[0] / v[1] if v[1] else float("nan") for kk, v in by_kind.items()},
            "failures": failures,
        }
        if mode == "centralized":
            out.update(figures)
        else:
            out["decentralized"] = figures
    return out


def _goals_apart(tasks: list[ArmTask], cfg: PlanningConfig) -> bool:
    """The two goal configurations keep the margin (checked with fcl), else the problem has no answer."""
    goals = []
    for task in tasks:
        from autonomy.planning.planner import goal_joints

        q, _ = goal_joints(task, JointLimits())
        if q is None:
            return False
        goals.append([_fcl(c, 0.0) for c in _caps(task, q)])
    req, best = fcl.DistanceRequest(), np.inf
    for a in goals[0]:
        for b in goals[1]:
            res = fcl.DistanceResult()
            best = min(best, fcl.distance(a, b, req, res))
    return bool(best > cfg.safety_margin_m + 5e-4)


def report(r: dict[str, object]) -> str:
    lines = [f"planning benchmark: {r['problems']} two-arm problems ({', '.join(KINDS)}), seed {r['seed']}"]
    d = r["decentralized"]
    assert isinstance(d, dict)
    rows = [
        ("success rate", "success_rate", "{:.3f}"),
        ("violations (independent fcl check)", "violations", "{:d}"),
        ("median ms per replan (one core)", "median_ms", "{:.1f}"),
        ("p95 ms per replan", "p95_ms", "{:.1f}"),
        ("SCO iterations, median", "iterations_median", "{:.0f}"),
        ("min clearance [mm]", "min_clearance_m", "{:.2f}"),
    ]
    lines.append(f"  {'':<38}{'centralized':>14}{'decentralized':>15}   target")
    for name, key, fmt in rows:
        a, b = r[key], d[key]
        if key == "min_clearance_m":
            a, b = float(a) * 1e3, float(b) * 1e3  # type: ignore[arg-type]
        t = TARGETS.get(key)
        target = "" if t is None else f"{'>=' if key == 'success_rate' else '<='} {t:g}"
        lines.append(f"  {name:<38}{fmt.format(a):>14}{fmt.format(b):>15}   {target}")
    kinds = r["by_kind"]
    assert isinstance(kinds, dict)
    lines.append("  success by kind (centralized): " + ", ".join(f"{k} {v:.2f}" for k, v in kinds.items()))
    if r["failures"]:
        lines.append(f"  centralized failures: {r['failures']}")
    if d["failures"]:
        lines.append(f"  decentralized failures: {d['failures']}")
    lines.append("  (the paper's trajopt took about 2 s per replan; cuRobo 31 ms median on a GPU)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench planning", __doc__)
    p.add_argument("--n", type=int, default=200, help="number of problems (default 200)")
    a = p.parse_args(argv)
    if a.n < 1:
        p.error("--n must be at least 1")
    t0 = time.time()
    res = run(a.seed, a.n)
    return finish(report(res), res, a.json, t0)


if __name__ == "__main__":
    raise SystemExit(main())
