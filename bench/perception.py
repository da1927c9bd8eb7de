"""Perception benchmark over seeded scenes, scored against the sim's truth.

    debride bench perception [--seed S] [--n N] [--held-out H] [--json]

Per scene: fragments detected (recall, precision, touching pairs split, centroid error against
the true top-face centroid), both grippers posed in view (position and orientation error), a
pickup check with a fragment held and one with nothing held, and the time perception takes for
fragments plus both grippers on one 1280x960 stereo pair (one core). Scenes cycle through the
layouts: random (separated), packed (touching pairs) and edge. Apart, as many scenes of six
diseased and three healthy fragments score the tissue classifier: precision and recall per
class against the truth. The tuning scenes come from
``--seed``; ``--held-out`` more from seed 10,000, never tuned on, are scored and reported apart.
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from autonomy.config import PerceptionConfig, SimConfig
from autonomy.geometry import Array, pose_error
from autonomy.harness.rig_calibration import calibrate_sim_rig, park_arms
from autonomy.kinematics import ARMS
from autonomy.perception.markers import pickup_check
from autonomy.perception.pipeline import Perception
from autonomy.perception.tissue import TISSUES
from autonomy.scene import Fragment, polygon_distance
from autonomy.sim.oracle import drive_true, true_grasp_pose
from autonomy.sim.world import SimWorld
from bench.common import finish, parser, say, with_held_out

LAYOUTS = ("random", "random", "random", "packed", "edge")
MATCH_M = 0.005  # a detection within 5 mm of a true fragment counts as finding it
TARGETS = {
    "recall_separated": 1.0,
    "precision_separated": 1.0,
    "lumps_split": 0.98,
    "centroid_rms_mm": 1.0,
    "gripper_pos_mm": 1.0,
    "gripper_deg": 2.0,
    "ms_per_pair": 10.0,
}


def _narrow_angle(outline: Array) -> float:
    best = (np.inf, 0.0)
    for a in np.linspace(0, np.pi, 90, endpoint=False):
        w = np.ptp(outline @ np.array([np.cos(a), np.sin(a)]))
        best = min(best, (w, a))
    return best[1]


def _place_grippers(world: SimWorld, rng: np.random.Generator) -> None:
    """Put both true grippers in view at random, clear of the fragments (as when approaching)."""
    centres = [np.array([f.x, f.y]) for f in world.scene.fragments]
    for arm in ARMS:
        for _ in range(30):
            x = rng.uniform(-0.055, 0.0) if arm == "left" else rng.uniform(0.0, 0.055)
            xy = np.array([x, rng.uniform(-0.01, 0.06)])
            if all(np.linalg.norm(xy - c) > 0.022 for c in centres):
                try:
                    T = true_grasp_pose(world, arm, xy[0], xy[1], rng.uniform(0, np.pi), rng.uniform(0.015, 0.035))
                    drive_true(world, arm, T, settle=2)
                    break
                except ValueError:
                    continue


def _score_fragments(world: SimWorld, dets: list) -> dict[str, object]:  # type: ignore[type-arg]
    truth = [f for f in world.truth.fragments() if f.status == "surface"]
    T = np.array([[f.fragment.x, f.fragment.y, f.fragment.height] for f in truth]).reshape(-1, 3)
    D = np.array([d.centroid for d in dets]).reshape(-1, 3)
    errs: list[float] = []
    found: set[int] = set()
    if len(T) and len(D):
        cost = np.linalg.norm(D[:, None, :] - T[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols):
            if cost[r, c] <= MATCH_M:
                errs.append(float(cost[r, c]))
                found.add(int(c))
    # Touching pairs: both of a pair found, separately.
    outlines = [f.fragment.outline_world() for f in truth]
    pairs = [
        (i, j)
        for i in range(len(truth))
        for j in range(i + 1, len(truth))
        if polygon_distance(outlines[i], outlines[j]) < 0.0005
    ]
    split = [i in found and j in found for i, j in pairs]
    return {
        "true": len(T),
        "detected": len(D),
        "found": len(found),
        "errors": errs,
        "pairs": len(pairs),
        "split": sum(split),
    }


def _pickup_cases(
    world: SimWorld,
    perception: Perception,
    cfg: PerceptionConfig,
    close_z: float = 0.0015,
    offsets: tuple[float, ...] = (0.0, 0.02),
) -> list[tuple[bool, bool]]:
    """(truly holding, check says holding) for a centred grasp and for a grasp beside the fragment;
    ``close_z``: the jaw tip's height where they close [m] (too high: a grasp that closed over the
    fragment, which stays below the lifted jaws)."""
    frag = world.scene.fragments[0]
    angle = _narrow_angle(frag.outline_world())
    out = []
    for offset in offsets:
        for arm in ARMS:
            if arm == "left" and frag.x > 0.03 or arm == "right" and frag.x < -0.03:
                continue
            try:
                x, y = frag.x, frag.y + offset
                drive_true(world, arm, true_grasp_pose(world, arm, x, y, angle, 0.02), settle=2)
                drive_true(world, arm, true_grasp_pose(world, arm, x, y, angle, close_z), settle=2)
                world.arms[arm].set_grasp(True)
                world.clock.wait_until_still()
                T = world.truth.T_world_gripper(arm)
                T[2, 3] += 0.02
                drive_true(world, arm, T, settle=2)
            except ValueError:
                continue
            holding = any(f.carried_by == arm for f in world.truth.fragments())
            frame = world.camera.capture()
            det = perception.detect(frame).grippers[arm]
            # The check uses the pose estimate the executor would have: the marks when seen, else
            # the truth blurred by the estimator's accuracy (1 mm, 2 deg).
            T_est = det.T_world_gripper if det.seen else _blur(world.truth.T_world_gripper(arm))
            check = pickup_check(frame.left, frame.right, perception.calib, T_est, world.truth.grasp(arm), cfg)
            out.append((holding, check.holding))
            world.arms[arm].set_grasp(False)
            world.clock.wait_until_still()
            break
    return out


def _blur(T: Array) -> Array:
    from autonomy.geometry import exp_so3, make

    rng = np.random.default_rng(0)
    return T @ make(exp_so3(np.deg2rad(rng.normal(0, 1.2, 3))), rng.normal(0, 0.0006, 3))


def run(seed: int = 0, n: int = 50) -> dict[str, object]:
    cv2.setNumThreads(1)
    base = SimConfig()
    say("calibrating the rig")
    calib = calibrate_sim_rig(SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=seed))
    cfg = PerceptionConfig()
    rng = np.random.default_rng([seed, 61])
    stats: dict[str, list] = {
        k: [] for k in ("sep", "all", "errors", "pairs", "gpos", "gdeg", "pickup", "pickup_over", "ms", "stages")
    }  # type: ignore[type-arg]
    reasons: dict[str, int] = {}
    for k in range(n):
        layout = LAYOUTS[k % len(LAYOUTS)]
        world = SimWorld(replace(base, scene=replace(base.scene, layout=layout)), seed=seed * 1000 + k)
        perception = Perception(calib, cfg, world.scene.receptacle)
        # Fragments with the arms parked clear of them (occlusion by a jaw is tested apart) ...
        park_arms(world)
        s = _score_fragments(world, list(perception.detect(world.camera.capture()).fragments))
        # ... then both grippers in view, approaching: the timed frame has fragments and grippers.
        _place_grippers(world, rng)
        frame = world.camera.capture()
        dets = perception.detect(frame)
        runs = [perception.detect(frame).timings for _ in range(3)]
        stats["ms"].append(float(np.median([t["total"] for t in runs])) * 1e3)
        stats["stages"].append({k: float(np.median([t[k] for t in runs])) * 1e3 for k in runs[0] if k != "total"})
        stats["all"].append(s)
        if layout != "packed":
            stats["sep"].append(s)
        stats["errors"].extend(s["errors"])  # type: ignore[arg-type]
        stats["pairs"].append((s["pairs"], s["split"]))
        for arm, g in dets.grippers.items():
            if g.seen:
                dp, dr = pose_error(g.T_world_gripper, world.truth.T_world_gripper(arm))  # type: ignore[arg-type]
                stats["gpos"].append(dp)
                stats["gdeg"].append(dr)
            else:
                reasons[g.reason] = reasons.get(g.reason, 0) + 1
        stats["pickup"].extend(_pickup_cases(world, perception, cfg))
        stats["pickup_over"].extend(_pickup_cases(world, perception, cfg, close_z=0.012, offsets=(0.0,)))
        if (k + 1) % 10 == 0 or k + 1 == n:
            say(f"scene {k + 1}/{n}")

    def ratio(key: str, num: str, den: str) -> float:
        a = sum(x[num] for x in stats[key])
        b = sum(x[den] for x in stats[key])
        return float(a / b) if b else 1.0

    tissue = _tissue_scores(base, calib, seed, n)
    clutter = _clutter_scores(base, calib, seed, max(n // 2, 1))
    errs = np.array(stats["errors"]) if stats["errors"] else np.zeros(1)
    pairs_total = sum(p for p, _ in stats["pairs"])
    pickup = stats["pickup"]
    return {
        "seed": seed,
        "scenes": n,
        "recall": ratio("all", "found", "true"),
        "precision": ratio("all", "found", "detected"),
        "recall_separated": ratio("sep", "found", "true"),
        "precision_separated": ratio("sep", "found", "detected"),
        "lumps_split": float(sum(s for _, s in stats["pairs"]) / pairs_total) if pairs_total else 1.0,
        "touching_pairs": pairs_total,
        "centroid_rms_mm": float(np.sqrt(np.mean(errs**2)) * 1e3),
        "centroid_max_mm": float(errs.max() * 1e3),
        "gripper_pos_mm": float(np.sqrt(np.mean(np.square(stats["gpos"]))) * 1e3) if stats["gpos"] else float("nan"),
        "gripper_deg": float(np.degrees(np.sqrt(np.mean(np.square(stats["gdeg"]))))) if stats["gdeg"] else float("nan"),
        "grippers_seen": len(stats["gpos"]) / (2 * n),
        "gripper_not_seen": reasons,
        "pickup_check_accuracy": float(np.mean([a == b for a, b in pickup])) if pickup else float("nan"),
        "pickup_cases": len(pickup),
        # jaws closed 12 mm over the fragment and lifted, the fragment still below them: should say empty
        "pickup_over_accuracy": (
            float(np.mean([a == b for a, b in stats["pickup_over"]])) if stats["pickup_over"] else float("nan")
        ),
        "pickup_over_cases": len(stats["pickup_over"]),
        "ms_per_pair": float(np.median(stats["ms"])),
        "ms_per_pair_p95": float(np.percentile(stats["ms"], 95)),
        "stage_ms": {k: float(np.median([st[k] for st in stats["stages"]])) for k in stats["stages"][0]},
        "tissue": tissue,
        "clutter": clutter,
    }


HEALTHY = 3  # healthy fragments among the six diseased ones of each tissue scene
STACK_XY_M, STACK_Z_M = 0.004, 0.0015  # a top seen this near a true one's centre and height is seen


def _clutter_scores(base: SimConfig, calib: object, seed: int, n: int) -> dict[str, object]:
    """Clutter (``layout=clutter``, arms parked): of the fragments lying on another and of those
    under them, the share seen (a detection within ``STACK_XY_M`` of its centre, its top within
    ``STACK_Z_M``), and the share of pairs seen as both their tops."""
    on = under = on_seen = under_seen = both = 0
    for k in range(n):
        world = SimWorld(replace(base, scene=replace(base.scene, layout="clutter")), seed=seed * 1000 + k)
        park_arms(world)
        dets = Perception(calib, PerceptionConfig(), world.scene.receptacle).detect(world.camera.capture()).fragments  # type: ignore[arg-type]

        def seen(f: Fragment, dets: list = dets) -> bool:  # type: ignore[type-arg]
            return any(
                np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]) <= STACK_XY_M
                and abs(f.z + f.height - d.centroid[2]) <= STACK_Z_M
                for d in dets
            )

        frags = world.scene.fragments
        for f in frags:
            if f.on is None:
                continue
            a, b = seen(f), seen(frags[f.on])
            on, under, on_seen, under_seen, both = on + 1, under + 1, on_seen + a, under_seen + b, both + (a and b)
    return {
        "scenes": n, "pairs": on, "on_seen": on_seen / max(on, 1), "under_seen": under_seen / max(under, 1),
        "pairs_seen": both / max(on, 1),
    }  # fmt: skip


def _tissue_scores(base: SimConfig, calib: object, seed: int, n: int) -> dict[str, object]:
    """The tissue classifier on ``n`` scenes of six diseased and ``HEALTHY`` healthy fragments (the
    layouts in turn, arms parked): each detection matched to the nearest true fragment (within
    4 mm), its class against the truth. Precision and recall per class (recall over every true
    fragment, a miss counting against it), and the confidence of the wrong ones."""
    counts = {(t, p): 0 for t in TISSUES for p in (*TISSUES, "missed")}
    wrong: list[float] = []
    for k in range(n):
        scene = replace(base.scene, layout=LAYOUTS[k % len(LAYOUTS)], healthy=HEALTHY)
        world = SimWorld(replace(base, scene=scene), seed=seed * 1000 + k)
        park_arms(world)
        dets = Perception(calib, PerceptionConfig(), world.scene.receptacle).detect(world.camera.capture()).fragments  # type: ignore[arg-type]
        frags = [fs.fragment for fs in world.truth.fragments()]
        seen = set()
        for d in dets:
            f = min(frags, key=lambda f: float(np.hypot(f.x - d.centroid[0], f.y - d.centroid[1])))
            if np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]) > 0.004 or f.id in seen:
                continue
            seen.add(f.id)
            counts[(f.tissue, d.tissue)] += 1
            if d.tissue != f.tissue:
                wrong.append(d.tissue_confidence)
        for f in frags:
            if f.id not in seen:
                counts[(f.tissue, "missed")] += 1
    out: dict[str, object] = {"scenes": n, "wrong_confidence": wrong}
    for c in TISSUES:
        said = sum(counts[(t, c)] for t in TISSUES)
        true = sum(counts[(c, p)] for p in (*TISSUES, "missed"))
        out[f"{c}_precision"] = counts[(c, c)] / said if said else 1.0
        out[f"{c}_recall"] = counts[(c, c)] / true if true else 1.0
        out[f"{c}_fragments"] = true
    out["confusion"] = {f"{t}->{p}": v for (t, p), v in counts.items()}
    return out


def report(r: dict[str, object]) -> str:
    lines = [f"perception benchmark: {r['scenes']} scenes (random, packed, edge layouts), seed {r['seed']}"]
    rows = [
        ("recall (all / separated)", f"{r['recall']:.3f} / {r['recall_separated']:.3f}", "recall_separated"),
        (
            "precision (all / separated)",
            f"{r['precision']:.3f} / {r['precision_separated']:.3f}",
            "precision_separated",
        ),
        (f"touching pairs split ({r['touching_pairs']} pairs)", f"{r['lumps_split']:.3f}", "lumps_split"),
        (
            "centroid error RMS / max [mm]",
            f"{r['centroid_rms_mm']:.3f} / {r['centroid_max_mm']:.3f}",
            "centroid_rms_mm",
        ),
        (f"gripper position RMS [mm] (seen {r['grippers_seen']:.0%})", f"{r['gripper_pos_mm']:.3f}", "gripper_pos_mm"),
        ("gripper orientation RMS [deg]", f"{r['gripper_deg']:.3f}", "gripper_deg"),
        (f"pickup check accuracy ({r['pickup_cases']} cases)", f"{r['pickup_check_accuracy']:.3f}", None),
        (
            f"  closed over a fragment left below ({r['pickup_over_cases']} cases)",
            f"{r['pickup_over_accuracy']:.3f}",
            None,
        ),
        (
            "ms per stereo pair, median / p95 (one core)",
            f"{r['ms_per_pair']:.2f} / {r['ms_per_pair_p95']:.2f}",
            "ms_per_pair",
        ),
    ]
    stages = r["stage_ms"]
    assert isinstance(stages, dict)
    rows.append(("  by stage (medians) " + " / ".join(stages), " / ".join(f"{v:.1f}" for v in stages.values()), None))
    for name, value, key in rows:
        target = ""
        if key:
            t = TARGETS[key]
            better_high = key in ("recall_separated", "precision_separated", "lumps_split")
            target = f"   target {'>=' if better_high else '<='} {t:g}"
        lines.append(f"  {name:<48} {value:>18}{target}")
    if r["gripper_not_seen"]:
        lines.append(f"  grippers not seen, by reason: {r['gripper_not_seen']}")
    t = r["tissue"]
    assert isinstance(t, dict)
    lines.append(
        f"  tissue, {t['scenes']} scenes of 6 diseased and {HEALTHY} healthy fragments: precision / recall,"
        f" diseased {t['diseased_precision']:.3f} / {t['diseased_recall']:.3f} ({t['diseased_fragments']}),"
        f" healthy {t['healthy_precision']:.3f} / {t['healthy_recall']:.3f} ({t['healthy_fragments']});"
        f" wrong ones' confidence {[round(c, 2) for c in t['wrong_confidence']]}"
    )
    c = r.get("clutter")
    if isinstance(c, dict):
        lines.append(
            f"  clutter, {c['scenes']} scenes ({c['pairs']} fragments lying on another): seen, on top {c['on_seen']:.3f},"
            f" under {c['under_seen']:.3f}, both of a pair {c['pairs_seen']:.3f}"
        )
    lines.append("  (the paper spent about 1 s of perception per replanning cycle)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench perception", __doc__)
    p.add_argument("--n", type=int, default=50, help="number of scenes (default 50)")
    p.add_argument("--held-out", type=int, default=20, help="held-out scenes, seed 10,000 (default 20; 0: none)")
    a = p.parse_args(argv)
    if a.n < 1 or a.held_out < 0:
        p.error("--n must be at least 1 and --held-out at least 0")
    t0 = time.time()
    text, res = with_held_out(run, report, a.seed, a.n, a.held_out, "perception benchmark:")
    return finish(text, res, a.json, t0)


if __name__ == "__main__":
    raise SystemExit(main())
