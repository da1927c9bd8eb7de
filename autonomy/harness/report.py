"""Trials aggregated into the paper's Table I, tidy CSVs and a chart of the time breakdown.

Works on the metrics dictionaries of ``TrialResult.metrics()`` (what ``debride trial --json``
prints and the server stores), so that a table can be made from any stored set of trials.
Averages follow the paper: time per fragment is total trial time over fragments removed; the
shares are of total arm time; failure modes are per cent of fragments.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from autonomy.harness.labelling import FAILURE_MODES
from autonomy.harness.trial import FAULT_LABELS, TISSUE_COUNTS, TrialResult

# Kehoe et al. 2014, Table I: local teleoperation (5 trials), autonomous one arm and two arms (10 each).
PAPER_TABLE1: dict[str, dict[str, Any]] = {
    "human": {"per_fragment_s": 29.0, "fragments": 30},
    "one arm": {
        "per_fragment_s": 91.8,
        "perception": 12.1,
        "planning": 32.8,
        "movement": 55.1,
        "waiting": None,
        "replans_per_fragment": 11.06,
        "fragments": 60,
        "failures": {"fragment_false_negative": 1.9, "grasp_failure": 3.5, "multiple_grasp": 5.2},
    },
    "two arms": {
        "per_fragment_s": 60.3,
        "perception": 10.0,
        "planning": 36.6,
        "movement": 45.7,
        "waiting": 7.7,
        "replans_per_fragment": 10.58,
        "fragments": 60,
        "failures": {
            "pickup_false_positive": 3.6,
            "grasp_failure": 3.6,
            "multiple_grasp": 7.1,
            "drop_en_route": 1.8,
        },
    },
}
PAPER_HUMAN_FAILURES = {"grasp_failure": 5.0}
SHARES = ("perception", "planning", "movement", "waiting")


def trial_id(m: dict[str, Any]) -> str:
    """A readable id for one trial's metrics: profile, arms, seed (and overrides, if any)."""
    base = f"{m['profile']}-{m['arms']}arm-seed{m['seed']}"
    return base + ("+" + ",".join(m["overrides"]) if m.get("overrides") else "")


def group_key(m: dict[str, Any]) -> str:
    arms = "one arm" if m["arms"] == 1 else "two arms"
    extra = f" [{', '.join(m['overrides'])}]" if m.get("overrides") else ""
    return f"{m['profile']}, {arms}{extra}"


def aggregate(trials: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Table I figures for one group of trials."""
    n = len(trials)
    total = sum(m["fragments_total"] for m in trials)
    removed = sum(m["fragments_removed"] for m in trials)
    seconds = sum(m["sim_seconds"] for m in trials)
    # Shares weighted by trial time, as the paper's totals are.
    shares = {
        k: sum(m["breakdown"][k] * m["sim_seconds"] for m in trials) / seconds if seconds else 0.0 for k in SHARES
    }
    plans = sum(m["replans_per_fragment"] * max(m["fragments_removed"], 1) for m in trials)
    bound = sum(m["motion_lower_bound_s"] for m in trials)
    return {
        "trials": n,
        "fragments": total,
        "removed": removed,
        "all_removed": sum(m["fragments_removed"] == m["fragments_total"] for m in trials),
        "per_fragment_s": seconds / removed if removed else float("nan"),
        **{k: 100.0 * v for k, v in shares.items()},
        "compute": 100.0 * sum(m["compute_share"] * m["sim_seconds"] for m in trials) / seconds if seconds else 0.0,
        "replans_per_fragment": plans / max(removed, 1),
        "failures": {k: 100.0 * sum(m["failures"][k] for m in trials) / max(total, 1) for k in FAILURE_MODES},
        "healthy": sum(m.get("tissue", {}).get("healthy_total", 0) for m in trials),
        # ours, beside the nine: healthy tissue taken, as a share of it; diseased left, of the fragments
        "healthy_removed": 100.0
        * sum(m.get("tissue", {}).get("healthy_removed", 0) for m in trials)
        / max(sum(m.get("tissue", {}).get("healthy_total", 0) for m in trials), 1),
        "diseased_left": 100.0 * sum(m.get("tissue", {}).get("diseased_left", 0) for m in trials) / max(total, 1),
        "collisions": sum(m["collisions"] for m in trials),
        "grasp_touches": sum(m.get("grasp_touches", 0) for m in trials),  # not collisions (stored before: 0)
        "grasp_touch_max_depth_m": max((m.get("grasp_touch_max_depth_m", 0.0) for m in trials), default=0.0),
        "min_clearance_m": min(
            (m["min_clearance_m"] for m in trials if m["min_clearance_m"] is not None), default=None
        ),
        "lower_bound_ratio": seconds / bound if bound else float("nan"),
        "bound_per_fragment_s": bound / max(total, 1),
    }


def table1(trials: Iterable[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Table I per group (profile, arms, overrides), in a stable order."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for m in trials:
        groups.setdefault(group_key(m), []).append(m)
    return {k: aggregate(v) for k, v in sorted(groups.items(), key=lambda kv: (kv[0].split(",")[0], kv[0]))}


def table1_csv(groups: dict[str, dict[str, Any]]) -> str:
    """Table I as tidy CSV: one row per group and figure (``group``, ``profile``, ``arms``,
    ``overrides``, ``figure``, ``value``), in the CSVs' vocabulary (docs/columns.md): shares and
    failure rates as fractions (``share_planning``, ``grasp_failure_rate``), seconds and metres
    in the names. The same for ``debride export table1 --format csv``, the API and the console."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("group", "profile", "arms", "overrides", "figure", "value"))
    for key, g in groups.items():
        profile, rest = key.split(", ", 1)
        arms = 1 if rest.startswith("one arm") else 2
        overrides = rest.split("[", 1)[1].rstrip("]").replace(", ", ";") if "[" in rest else ""
        figures: list[tuple[str, Any]] = [
            ("trials", g["trials"]),
            ("fragments_total", g["fragments"]),
            ("fragments_removed", g["removed"]),
            ("trials_all_removed", g["all_removed"]),
            ("per_fragment_s", g["per_fragment_s"]),
            *((f"share_{k}", g[k] / 100.0) for k in SHARES),
            ("compute_share", g["compute"] / 100.0),
            ("replans_per_fragment", g["replans_per_fragment"]),
            *((f"{k}_rate", g["failures"][k] / 100.0) for k in FAILURE_MODES),
            ("collisions", g["collisions"]),
            ("grasp_touches", g["grasp_touches"]),
            ("grasp_touch_max_depth_m", g["grasp_touch_max_depth_m"]),
            ("min_clearance_m", g["min_clearance_m"]),
            ("lower_bound_ratio", g["lower_bound_ratio"]),
            ("bound_per_fragment_s", g["bound_per_fragment_s"]),
        ]
        for name, value in figures:
            w.writerow((key, profile, arms, overrides, name, _plain(value)))
    return buf.getvalue()


def speedups(groups: dict[str, dict[str, Any]]) -> dict[str, float]:
    """Two arms over one arm (time per fragment), per profile and overrides."""
    out = {}
    for k, g in groups.items():
        if ", one arm" in k:
            twin = k.replace(", one arm", ", two arms")
            if twin in groups and groups[twin]["per_fragment_s"] > 0:
                out[k.replace(", one arm", "")] = g["per_fragment_s"] / groups[twin]["per_fragment_s"]
    return out


def _f(v: Any, fmt: str = "{:.1f}") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return fmt.format(v)


def format_table1(groups: dict[str, dict[str, Any]]) -> str:
    """Table I as text: our groups side by side with the paper's columns."""
    cols = list(groups)
    paper_cols = ["Kehoe 2014: human", "Kehoe 2014: one arm", "Kehoe 2014: two arms"]
    paper = [PAPER_TABLE1["human"], PAPER_TABLE1["one arm"], PAPER_TABLE1["two arms"]]
    rows: list[tuple[str, list[str]]] = []

    def row(label: str, ours: list[str], theirs: list[str]) -> None:
        rows.append((label, ours + theirs))

    row("Trials", [str(groups[c]["trials"]) for c in cols], ["5", "10", "10"])
    row(
        "Fragments (removed / total)",
        [f"{groups[c]['removed']}/{groups[c]['fragments']}" for c in cols],
        ["30", "60", "60"],
    )
    row(
        "Average time per fragment (s)",
        [_f(groups[c]["per_fragment_s"]) for c in cols],
        [_f(p.get("per_fragment_s")) for p in paper],
    )
    for k, label in (
        ("perception", "for perception (%)"),
        ("planning", "for planning (%)"),
        ("movement", "for arm movement (%)"),
        ("waiting", "waiting on other arm (%)"),
    ):
        row(f"  {label}", [_f(groups[c][k]) for c in cols], [_f(p.get(k)) for p in paper])
    row("  compute, perception + planning (%)", [_f(groups[c]["compute"], "{:.2f}") for c in cols], ["-", "-", "-"])
    row(
        "Replanning steps per fragment",
        [_f(groups[c]["replans_per_fragment"], "{:.2f}") for c in cols],
        ["-", "11.06", "10.58"],
    )
    for mode in FAILURE_MODES:
        label = mode.replace("_", " ").capitalize() + " (%)"
        theirs = [
            _f(PAPER_HUMAN_FAILURES.get(mode, 0.0)),
            _f(PAPER_TABLE1["one arm"]["failures"].get(mode, 0.0)),
            _f(PAPER_TABLE1["two arms"]["failures"].get(mode, 0.0)),
        ]
        row(label, [_f(groups[c]["failures"][mode]) for c in cols], theirs)
    if any(groups[c].get("healthy") for c in cols):  # scenes with healthy tissue (ours, beside the nine)
        row("Healthy tissue taken (% of it)", [_f(groups[c]["healthy_removed"]) for c in cols], ["-", "-", "-"])
        row("Diseased tissue left (%)", [_f(groups[c]["diseased_left"]) for c in cols], ["-", "-", "-"])
    row("Collisions", [str(groups[c]["collisions"]) for c in cols], ["-", "0", "0"])
    row(
        "  grasps' touches of the surface (deepest mm)",
        [f"{groups[c]['grasp_touches']} ({groups[c]['grasp_touch_max_depth_m'] * 1e3:.2f})" for c in cols],
        ["-", "-", "-"],
    )
    row("Min true clearance (mm)", [_f(_mm(groups[c]["min_clearance_m"]), "{:.2f}") for c in cols], ["-", "-", "-"])
    row("Motion lower bound per fragment (s)", [_f(groups[c]["bound_per_fragment_s"]) for c in cols], ["-", "-", "-"])
    row(
        "Trial time / motion lower bound", [_f(groups[c]["lower_bound_ratio"], "{:.2f}") for c in cols], ["-", "-", "-"]
    )
    headers = cols + paper_cols
    width0 = max(len(r[0]) for r in rows) + 2
    widths = [max(len(h), *(len(r[1][i]) for r in rows)) + 2 for i, h in enumerate(headers)]
    lines = [
        "TABLE I (ours beside Kehoe et al. 2014)",
        " " * width0 + "".join(h.rjust(w) for h, w in zip(headers, widths)),
    ]
    for label, vals in rows:
        lines.append(label.ljust(width0) + "".join(v.rjust(w) for v, w in zip(vals, widths)))
    sp = speedups(groups)
    for k, v in sp.items():
        lines.append(f"two arms over one arm, {k}: {v:.2f}x (Kehoe 2014: 1.52x)")
    return "\n".join(lines)


def _mm(v: float | None) -> float | None:
    return None if v is None else v * 1e3


# ---- CSV ----------------------------------------------------------------------------------------
TISSUE_COLUMNS = TISSUE_COUNTS
TRIAL_COLUMNS = (
    "trial_id",
    "trial_label",
    "seed",
    "profile",
    "arms",
    "overrides",
    "fragments_total",
    "fragments_removed",
    "sim_seconds",
    "per_fragment_s",
    *(f"share_{k}" for k in SHARES),
    "compute_share",
    "replans_per_fragment",
    *FAILURE_MODES,
    *TISSUE_COLUMNS,  # ours, beside the paper's nine: what became of healthy and diseased tissue
    *FAULT_LABELS,  # ours, apart from the paper's nine: what the brain met of faults
    "collisions",
    "grasp_touches",
    "min_clearance_m",
    "motion_lower_bound_s",
    "lower_bound_ratio",
    "stop_reason",
    "cycles",
    "looks",
    "wall_seconds",
)


# The other tables, the same in an experiment's folder and in ``debride export`` (docs/columns.md).
FRAGMENT_COLUMNS = (
    "trial_id", "fragment_id", "arm", "x", "y", "t_start", "t_end", "removed", "stage", "reason", "replans",
    "perception_s", "planning_s", "movement_s", "waiting_s",
)  # fmt: skip
FAILURE_COLUMNS = ("trial_id", "t", "arm", "mode", "fragment_id", "detail", "source", "by", "created_at")
COLLISION_COLUMNS = ("trial_id", "t_start", "t_end", "a", "b", "kind", "depth_m", "classification")


def trial_row(m: dict[str, Any], tid: int | str | None = None) -> dict[str, Any]:
    """One trial's metrics as a row of TRIAL_COLUMNS; ``tid``: its stored id (else its label)."""
    row = {k: m.get(k) for k in TRIAL_COLUMNS}
    row["trial_label"] = trial_id(m)
    row["trial_id"] = tid if tid is not None else row["trial_label"]
    row["overrides"] = ";".join(m.get("overrides", []))
    for k in SHARES:
        row[f"share_{k}"] = m["breakdown"][k]
    for k in FAILURE_MODES:
        row[k] = m["failures"][k]
    for k in TISSUE_COLUMNS:
        row[k] = m.get("tissue", {}).get(k)
    for k in FAULT_LABELS:
        row[k] = m.get("fault_labels", {}).get(k)
    return row


def write_csvs(results: Sequence[TrialResult], out: Path | str, ids: Sequence[int | None] | None = None) -> list[Path]:
    """trials.csv (one row per trial), fragments.csv (per attempt at a fragment), failures.csv,
    collisions.csv (per contact episode: the bodies, its kind, when, its deepest [m], and whether
    it was a collision or a grasp's touch of the surface), in the columns of ``debride export``.
    ``ids``: the trials' ids in the database they were stored in (else, or where None, their labels)."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    ids = list(ids) if ids is not None else [None] * len(results)
    tids: list[int | str] = [i if i is not None else trial_id(r.metrics()) for r, i in zip(results, ids)]
    paths = [d / "trials.csv", d / "fragments.csv", d / "failures.csv", d / "collisions.csv"]
    tables: list[tuple[Sequence[str], list[dict[str, Any]]]] = [
        (TRIAL_COLUMNS, [trial_row(r.metrics(), t) for r, t in zip(results, tids)]),
        (FRAGMENT_COLUMNS, [{"trial_id": t, **a} for r, t in zip(results, tids) for a in r.attempt_rows()]),
        (
            FAILURE_COLUMNS,
            [
                {
                    "trial_id": t,
                    "t": f.t,
                    "arm": f.arm,
                    "mode": f.mode,
                    "fragment_id": f.fragment,
                    "detail": f.detail,
                    "source": "truth",
                    "by": None,
                    "created_at": None,
                }
                for r, t in zip(results, tids)
                for f in r.failures
            ],
        ),  # fmt: skip
        (COLLISION_COLUMNS, [{"trial_id": t, **c} for r, t in zip(results, tids) for c in r.contacts]),
    ]
    for path, (cols, rows) in zip(paths, tables):
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(cols), extrasaction="ignore")
            w.writeheader()
            for row in rows:
                w.writerow({k: _plain(v) for k, v in row.items()})
    return paths


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    return v


# ---- chart --------------------------------------------------------------------------------------
SHARE_COLOURS = {
    "perception": (200, 140, 40),
    "planning": (60, 60, 210),
    "movement": (70, 160, 70),
    "waiting": (160, 160, 160),
}


def breakdown_chart(groups: dict[str, dict[str, Any]], path: Path | str, include_paper: bool = True) -> None:
    """Horizontal bars of seconds per fragment, split into the four shares, ours and the paper's."""
    bars: list[tuple[str, float, dict[str, float]]] = []
    for k, g in groups.items():
        bars.append((k, g["per_fragment_s"], {s: g[s] for s in SHARES}))
    if include_paper:
        for k in ("one arm", "two arms"):
            p = PAPER_TABLE1[k]
            bars.append((f"Kehoe 2014, {k}", p["per_fragment_s"], {s: p[s] or 0.0 for s in SHARES}))
    W, row_h, left, top = 980, 34, 300, 60
    H = top + row_h * len(bars) + 70
    img = np.full((H, W, 3), 255, np.uint8)
    vmax = max((b[1] for b in bars if np.isfinite(b[1])), default=1.0) * 1.05
    scale = (W - left - 40) / vmax
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, "Time per fragment [s], split as in Table I", (20, 32), font, 0.7, (0, 0, 0), 2, cv2.LINE_AA)
    for i, (label, total, shares) in enumerate(bars):
        y = top + i * row_h
        cv2.putText(img, label[:40], (10, y + 21), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        if not np.isfinite(total):
            continue
        x = left
        norm = sum(shares.values()) or 1.0
        for s in SHARES:
            w = int(round(total * shares[s] / norm * scale))
            cv2.rectangle(img, (x, y + 6), (x + w, y + row_h - 6), SHARE_COLOURS[s], -1)
            x += w
        cv2.putText(img, f"{total:.1f}", (x + 6, y + 21), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    y = H - 30
    x = left
    for s in SHARES:
        cv2.rectangle(img, (x, y - 12), (x + 16, y + 2), SHARE_COLOURS[s], -1)
        cv2.putText(img, s, (x + 22, y), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        x += 150
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write the chart to {path}")
