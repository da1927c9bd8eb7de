"""The trajectory problem as data: variables, costs and linearised constraints.

A plan is T waypoints per arm in joint space; the arm moves linearly in joint space between
them (as the executor does). The first waypoint is the arm's current configuration. For each
planned arm the variables are waypoints 1..T-1; an arm that is not planned (the other arm in
decentralized mode) follows a given path and is an obstacle that moves.

``Problem.linearize(X)`` evaluates everything at waypoints X and returns the numbers of a
convex model around them; the sparsity of that model never changes (a fixed number of
collision rows per interval, filled with the worst pairs found), so the QP solver only
updates values between iterations.

Collision is checked between waypoints, not only at them: each interval is sub-sampled so
that no capsule point moves more than ``sample_spacing_m`` between samples, and every
distance is reduced by half the motion to the neighbouring samples, which bounds how much
closer the bodies can come between samples. Sub-samples follow the true joint-space motion,
so the bulge of rotation about the remote centre past the chord is in them.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from autonomy.config import PlanningConfig
from autonomy.geometry import Array, log_so3, skew
from autonomy.planning.arm_model import CAPSULE_NAMES, CAPSULE_RADII, cross
from autonomy.planning.collision import Box, Relief, segment_box, segment_plane_z, segment_segment
from autonomy.planning.task import ArmTask, Linearization, Sampling

JOINT_WEIGHT = np.array([1.0, 1.0, 10.0, 1.0, 1.0, 1.0])  # insertion [m] counts 10x a radian
COLLISION_SCALE = 1e3  # collision and position residuals in mm inside the QP
ROTATION_SCALE = 10.0  # rotation residuals in units of 0.1 rad
CAMERA_SCALE = 10.0
SURFACE = "worksurface"
MAX_SUBSAMPLES = 24  # per waypoint interval


_LAYOUT_FIELDS = (
    "n_q", "slack_tgt", "slack_coll", "slack_cam", "n", "n_env", "n_arm", "coll_cols", "coll_width",
    "_row_interval", "m", "csc_perm", "A_pattern",
)  # fmt: skip
_LAYOUTS: dict[tuple[int, int, bool, int, int], dict[str, object]] = {}


class Problem:
    """The planning problem for one or two arms (see module docstring)."""

    def __init__(
        self,
        tasks: list[ArmTask],
        obstacles: list[Box],
        cfg: PlanningConfig,
        initial: list[Array],
        camera_position: Array,
    ) -> None:
        self.tasks = tasks
        self.cfg = cfg
        self.T = cfg.waypoints
        self.obstacles = obstacles
        self.camera = np.asarray(camera_position, dtype=float)
        self.planned = [k for k, t in enumerate(tasks) if t.planned]
        self.initial = initial
        self.pairs_arm = len(tasks) == 2 and cfg.avoid_arms  # off only to test the safety monitor
        self.n_cam = len(self.planned) * max(self.T - 2, 0)
        self._laid_out = False
        self._ends_geo: list[tuple[Array, Array, Array, Array]] | None = None
        self._cam_min = self._camera_requirement()
        self._allow_env, self._allow_arm = self._allowances()
        # Fixed for the optimisation (so that the merit is smooth); room for intervals to grow.
        self.smp = self.sampling(initial, headroom=1.5)

    def shape_key(self) -> tuple[int, int, bool, int, int]:
        """What the layout depends on: problems with the same key share it (and their QP's sparsity)."""
        return (self.T, len(self.planned), self.pairs_arm, self.cfg.env_slots, self.cfg.arm_slots)

    def layout(self) -> None:
        """Build the variable and row layout and the fixed sparsity (once per problem shape)."""
        if self._laid_out:
            return
        key = self.shape_key()
        if key not in _LAYOUTS:
            self._build_layout()
            _LAYOUTS[key] = {name: getattr(self, name) for name in _LAYOUT_FIELDS}
        else:
            self.__dict__.update(_LAYOUTS[key])
        self._laid_out = True

    # ----- layout and fixed sparsity -------------------------------------------------------

    def q_index(self, arm_slot: int, t: int) -> int:
        """First variable index of waypoint t (1..T-1) of the arm_slot-th planned arm."""
        return (arm_slot * (self.T - 1) + (t - 1)) * 6

    def _build_layout(self) -> None:
        T, cfg = self.T, self.cfg
        P = len(self.planned)
        n_q = P * (T - 1) * 6
        n_env = P * (T - 1) * cfg.env_slots
        n_arm = (T - 1) * cfg.arm_slots if self.pairs_arm else 0
        n_cam = P * max(T - 2, 0)
        n_tgt = P * 6
        self.n_q = n_q
        self.slack_tgt = n_q
        self.slack_coll = n_q + n_tgt
        self.slack_cam = self.slack_coll + n_env + n_arm
        self.n = self.slack_cam + n_cam
        self.n_env, self.n_arm, self.n_cam = n_env, n_arm, n_cam
        rows: list[int] = []
        cols: list[int] = []
        r = 0
        # Bounds on every variable (trust region, joint limits, slack >= 0).
        for i in range(self.n):
            rows.append(r)
            cols.append(i)
            r += 1
        # Steps: q_t - q_{t-1} within the step limit.
        for a in range(P):
            for t in range(1, T):
                for d in range(6):
                    rows.append(r)
                    cols.append(self.q_index(a, t) + d)
                    if t > 1:
                        rows.append(r)
                        cols.append(self.q_index(a, t - 1) + d)
                    r += 1
        # Target: +-(J q_T) - s <= ..., 12 rows per planned arm.
        for a in range(P):
            for _side in range(2):
                for d in range(6):
                    for c in range(6):
                        rows.append(r)
                        cols.append(self.q_index(a, T - 1) + c)
                    rows.append(r)
                    cols.append(self.slack_tgt + 6 * a + d)
                    r += 1
        # Collision rows: fixed columns per slot.
        self.coll_cols: list[list[int]] = []
        for a in range(P):
            for i in range(T - 1):
                for _ in range(cfg.env_slots):
                    self.coll_cols.append(self._interval_cols([a], i))
        for i in range(T - 1 if self.pairs_arm else 0):
            for _ in range(cfg.arm_slots):
                self.coll_cols.append(self._interval_cols(list(range(P)), i))
        self.coll_width = max((len(c) for c in self.coll_cols), default=0)
        row_interval = []
        for _a in range(P):
            for i in range(T - 1):
                row_interval += [i] * cfg.env_slots
        for i in range(T - 1 if self.pairs_arm else 0):
            row_interval += [i] * cfg.arm_slots
        self._row_interval = np.array(row_interval, dtype=int)
        for s, cc in enumerate(self.coll_cols):
            for c in cc:
                rows.append(r)
                cols.append(c)
            rows.append(r)
            cols.append(self.slack_coll + s)
            r += 1
        for a in range(P):
            for t in range(1, T - 1):
                for d in range(6):
                    rows.append(r)
                    cols.append(self.q_index(a, t) + d)
                rows.append(r)
                cols.append(self.slack_cam + a * (T - 2) + (t - 1))
                r += 1
        self.m = r
        order = np.arange(len(rows))
        A = sp.csc_matrix((order + 1.0, (rows, cols)), shape=(self.m, self.n))
        self.csc_perm = A.data.astype(int) - 1  # CSC position -> entry order
        self.A_pattern = A

    def _interval_cols(self, arm_slots: list[int], i: int) -> list[int]:
        """Columns of waypoints i (when a variable) and i+1 of the given planned arms."""
        out: list[int] = []
        for a in arm_slots:
            for t in (i, i + 1):
                if t >= 1:
                    out.extend(range(self.q_index(a, t), self.q_index(a, t) + 6))
        return out

    # ----- cost ------------------------------------------------------------------------------

    def cost_matrices(self) -> tuple[sp.csc_matrix, Array, float]:
        """0.5 x'Px + c'x + const = smoothness (weighted squared joint steps); P full (symmetric)."""
        T, P = self.T, len(self.planned)
        w = JOINT_WEIGHT**2
        diag = np.zeros(self.n)
        off_r: list[int] = []
        off_c: list[int] = []
        off_v: list[float] = []
        c = np.zeros(self.n)
        const = 0.0
        for a, k in enumerate(self.planned):
            q0 = self.tasks[k].q_start
            for t in range(1, T):
                i = self.q_index(a, t)
                diag[i : i + 6] += 2 * w
                if t < T - 1:
                    diag[i : i + 6] += 2 * w
                    j = self.q_index(a, t + 1)
                    off_r.extend(range(i, i + 6))
                    off_c.extend(range(j, j + 6))
                    off_v.extend(-2 * w)
            i1 = self.q_index(a, 1)
            c[i1 : i1 + 6] = -2 * w * q0
            const += float(w @ q0**2)
        del P
        off = sp.csc_matrix((off_v, (off_r, off_c)), shape=(self.n, self.n))
        return sp.csc_matrix(sp.diags(diag) + off + off.T), c, const

    def smoothness(self, X: list[Array]) -> float:
        return float(sum(np.sum((JOINT_WEIGHT * np.diff(X[k], axis=0)) ** 2) for k in self.planned))

    # ----- variables <-> waypoints -----------------------------------------------------------

    def pack(self, X: list[Array]) -> Array:
        x = np.zeros(self.n)
        for a, k in enumerate(self.planned):
            x[self.q_index(a, 1) : self.q_index(a, 1) + (self.T - 1) * 6] = X[k][1:].ravel()
        return x

    def unpack(self, x: Array) -> list[Array]:
        out = []
        for k, task in enumerate(self.tasks):
            if task.planned:
                a = self.planned.index(k)
                q = x[self.q_index(a, 1) : self.q_index(a, 1) + (self.T - 1) * 6].reshape(self.T - 1, 6)
                out.append(np.vstack([task.q_start, q]))
            else:
                assert task.path is not None
                out.append(task.path)
        return out

    # ----- evaluation ------------------------------------------------------------------------

    def sampling(self, X: list[Array], headroom: float = 1.0) -> Sampling:
        """Sub-samples per interval so that no capsule point moves more than the spacing between samples."""
        worst = 0.0
        for task, Xa in zip(self.tasks, X):
            a, b = task.geometry.capsules(task.geometry.world_frames(Xa))
            move = np.maximum(np.linalg.norm(np.diff(a, axis=0), axis=2), np.linalg.norm(np.diff(b, axis=0), axis=2))
            worst = max(worst, float(move.max()))
        k = int(np.clip(np.ceil(headroom * worst / self.cfg.sample_spacing_m), 2, MAX_SUBSAMPLES))
        return Sampling.uniform(self.T, k)

    def _geometry(self, X: list[Array], smp: Sampling, padded: bool = True) -> list[tuple[Array, Array, Array, Array]]:
        """Per arm at every sub-sample: frames, capsule ends a, b, and the motion pad (S, C).

        The pad is half the motion to the neighbouring samples: how much closer a point can
        come between samples. The first and last samples are the start and the goal, where
        the arm is at rest, and get none.
        """
        geo = []
        for task, Xa in zip(self.tasks, X):
            F = task.geometry.world_frames(smp.configurations(Xa))
            a, b = task.geometry.capsules(F)
            move = np.maximum(np.linalg.norm(np.diff(a, axis=0), axis=2), np.linalg.norm(np.diff(b, axis=0), axis=2))
            pad = np.zeros_like(a[:, :, 0])
            pad[:-1] = np.maximum(pad[:-1], move)
            pad[1:] = np.maximum(pad[1:], move)
            pad[0] = pad[-1] = 0.0
            geo.append((F, a, b, 0.5 * 1.05 * pad if padded else np.zeros_like(pad)))
        return geo

    def _arm_distances(self, geo: list[tuple[Array, Array, Array, Array]]) -> tuple[Array, Array, Array, Array]:
        """Arm-arm clearances (S, C*C) with the motion pads applied, fractions s0, s1 and normals."""
        (_, a0, b0, p0), (_, a1, b1, p1) = geo
        S, C = a0.shape[:2]
        A0 = np.repeat(a0, C, axis=1).reshape(-1, 3)
        B0 = np.repeat(b0, C, axis=1).reshape(-1, 3)
        A1 = np.tile(a1, (1, C, 1)).reshape(-1, 3)
        B1 = np.tile(b1, (1, C, 1)).reshape(-1, 3)
        dist, s0, s1, n = segment_segment(A0, B0, A1, B1)
        rad = (CAPSULE_RADII[:, None] + CAPSULE_RADII[None, :]).ravel()
        padsum = (p0[:, :, None] + p1[:, None, :]).reshape(S, C * C)
        d = dist.reshape(S, C * C) - rad[None] - padsum
        return d, s0.reshape(S, C * C), s1.reshape(S, C * C), n.reshape(S, C * C, 3)

    def _env(
        self, k: int, a: Array, b: Array, pad: Array, reach: float | None = None
    ) -> tuple[Array, Array, Array, list[str]]:
        """Arm k's clearances to the surface and boxes (S, C, O) with pads applied, fractions, normals."""
        d, s, n, names = self._env_distances(self.tasks[k], a, b, reach)
        return d - CAPSULE_RADII[None, :, None] - pad[:, :, None], s, n, names

    def _allowances(self) -> tuple[dict[int, Array], Array | None]:
        """Clearance required per pair [m]: the margin, or less where the start or goal itself is closer.

        An arm that starts with its jaws on the surface (after a grasp) or must end there (to
        grasp) is allowed that close to the surface or the box it reaches; such a pair may not
        come closer than it is at its start or goal. The two arms are allowed inside the margin
        of each other only where they start so (they must be able to part); goals that close
        are a conflict the caller reports (see ``goal_conflict``).
        """
        geo = self._ends_geometry()
        margin = self.cfg.safety_margin_m
        env = {}
        for k in self.planned:
            d, _, _, _ = self._env(k, geo[k][1], geo[k][2], geo[k][3])
            env[k] = np.minimum(margin, d.min(axis=0) - 1e-4)
        arm = None
        if self.pairs_arm:
            d, _, _, _ = self._arm_distances(geo)
            arm = np.minimum(self.cfg.arm_margin_m, d[0] - 1e-4)
        return env, arm

    def _ends_geometry(self) -> list[tuple[Array, Array, Array, Array]]:
        """The arms at their starts and goals (two samples, no motion pads), computed once."""
        if self._ends_geo is None:
            ends = [np.vstack([t.q_start, X[-1]]) for t, X in zip(self.tasks, self.initial)]
            self._ends_geo = self._geometry(ends, Sampling(np.array([0, 0]), np.array([0.0, 1.0]), np.array([[0, 1]])))
        return self._ends_geo

    def goal_conflict(self) -> float | None:
        """The two arms' clearance [m] at their goals when it is below the margin, else None."""
        if not self.pairs_arm:
            return None
        d = float(self._arm_distances(self._ends_geometry())[0][1].min())
        return d if d < self.cfg.arm_margin_m else None

    def goal_penetration(self) -> tuple[int, float, str] | None:
        """A planned arm whose goal puts it inside the surface or an obstacle it may not touch:
        (task index, depth [m], what it hits); None when every goal is free. Closer than the
        margin is allowed (the jaws at a grasp); inside is not: no plan can end there."""
        geo = self._ends_geometry()
        for k in self.planned:
            d, _, _, names = self._env(k, geo[k][1], geo[k][2], geo[k][3])
            goal = d[-1]  # (C, O) at the goal
            if goal.min() < 0:
                o = int(np.unravel_index(np.argmin(goal), goal.shape)[1])
                return k, float(-goal.min()), names[o]
        return None

    def clearance(self, X: list[Array], smp: Sampling | None = None) -> tuple[float, float, str]:
        """(smallest clearance [m], smallest clearance beyond what each pair requires [m], between what).

        Over the sampled motion with the motion bound applied; >= 0 in the second means the
        plan keeps every required clearance.
        """
        smp = smp or self.sampling(X)
        geo = self._geometry(X, smp)
        best, slack, worst = np.inf, np.inf, ""
        for k in self.planned:
            _, a, b, pad = geo[k]
            d, _, _, names = self._env(k, a, b, pad)
            if not d.size:
                continue
            best = min(best, float(d.min()))
            e = d - self._allow_env[k][None]
            if float(e.min()) < slack:
                _, c, o = np.unravel_index(int(np.argmin(e)), e.shape)
                slack, worst = float(e.min()), f"{self.tasks[k].geometry.arm}.{CAPSULE_NAMES[c]} - {names[o]}"
        if self.pairs_arm:
            assert self._allow_arm is not None
            d, _, _, _ = self._arm_distances(geo)
            best = min(best, float(d.min()))
            e = d - self._allow_arm[None]
            if float(e.min()) < slack:
                _, p = np.unravel_index(int(np.argmin(e)), e.shape)
                C = len(CAPSULE_NAMES)
                slack = float(e.min())
                arms = [t.geometry.arm for t in self.tasks]
                worst = f"{arms[0]}.{CAPSULE_NAMES[p // C]} - {arms[1]}.{CAPSULE_NAMES[p % C]}"
        return best, slack, worst

    def linearize(self, X: list[Array], model: bool = True) -> Linearization:
        """Evaluate at waypoints X; with ``model`` also the QP rows (else only the true values)."""
        if model:
            self.layout()
        cfg = self.cfg
        smp = self.smp
        # The motion pads enter as constants of each step's model; the ratio test absorbs
        # their change. With them the clearances bound the whole motion, not only the samples.
        geo = self._geometry(X, smp)
        buffer = cfg.buffer_m
        n_rows = len(self.coll_cols) if model else 0
        source = np.full((n_rows, 3), -1, dtype=int)
        coll_d = np.full(n_rows, 1e3)
        coll_g = np.zeros((n_rows, self.coll_width if model else 0))
        best, slack, worst = np.inf, np.inf, ""
        row = 0
        for k in self.planned:
            task = self.tasks[k]
            F, a, b, pad = geo[k]
            # Without the QP's rows only clearances near the requirement matter; farther boxes
            # (by a cheap lower bound) are left at infinity.
            reach = None if model else cfg.safety_margin_m + cfg.buffer_m + float(CAPSULE_RADII.max() + pad.max())
            d, s, n, names = self._env(k, a, b, pad, reach)
            full = self._allow_env[k] >= cfg.safety_margin_m
            e = d - self._allow_env[k][None] - buffer * full[None]  # >= 0 wanted
            best = min(best, float(d.min()))
            if float(e.min()) < slack:
                _, c, o = np.unravel_index(int(np.argmin(e)), e.shape)
                slack, worst = float(e.min()), f"{task.geometry.arm}.{CAPSULE_NAMES[c]} - {names[o]}"
            if not model:
                continue
            C, n_obj = d.shape[1], d.shape[2]
            j, p, ebest, tau = self._worst_pairs(e.reshape(len(e), C * n_obj), smp, cfg.env_slots)
            caps, objs = np.divmod(p, n_obj)
            J = task.geometry.capsule_point_jacobian(F[j], a[j, caps], b[j, caps], s[j, caps, objs], caps)
            g = np.einsum("ki,kij->kj", n[j, caps, objs], J)
            rows = row + np.arange(len(j))
            self._fill(coll_d, coll_g, rows, ebest, [g], tau, cfg)
            source[rows] = np.stack([np.full(len(j), k), j, p], axis=1)
            row += len(j)
        if self.pairs_arm:
            assert self._allow_arm is not None
            (F0, a0, b0, _), (F1, a1, b1, _) = geo
            C = a0.shape[1]
            d, s0, s1, n = self._arm_distances(geo)
            e = d - self._allow_arm[None] - buffer * (self._allow_arm >= cfg.arm_margin_m)[None]
            best = min(best, float(d.min()))
            if float(e.min()) < slack:
                _, q = np.unravel_index(int(np.argmin(e)), e.shape)
                slack = float(e.min())
                arms = [t.geometry.arm for t in self.tasks]
                worst = f"{arms[0]}.{CAPSULE_NAMES[q // C]} - {arms[1]}.{CAPSULE_NAMES[q % C]}"
        if self.pairs_arm and model:
            j, p, ebest, tau = self._worst_pairs(e, smp, cfg.arm_slots)
            c0, c1 = np.divmod(p, C)
            grads = []
            for k, (F, a, b, sc, sign, cs) in enumerate(((F0, a0, b0, s0, 1.0, c0), (F1, a1, b1, s1, -1.0, c1))):
                if self.tasks[k].planned:
                    J = self.tasks[k].geometry.capsule_point_jacobian(F[j], a[j, cs], b[j, cs], sc[j, p], cs)
                    grads.append(sign * np.einsum("ki,kij->kj", n[j, p], J))
            rows = row + np.arange(len(j))
            self._fill(coll_d, coll_g, rows, ebest, grads, tau, cfg)
            source[rows] = np.stack([np.full(len(j), -1), j, p], axis=1)
        waypoints = np.arange(self.T) * (smp.interval_samples.shape[1] - 1)
        t_err, t_jac, cam_c, cam_g = self._target_and_camera(X, [g[0][waypoints] for g in geo])
        return Linearization(
            X, self.smoothness(X), t_err, t_jac, coll_d, coll_g, cam_c, cam_g, source, float(best), float(slack), worst
        )

    def _target_and_camera(self, X: list[Array], frames: list[Array]) -> tuple[Array, Array, Array, Array]:
        """Target residuals and Jacobians, and camera-facing rows; ``frames`` per arm at the waypoints."""
        T = self.T
        P = len(self.planned)
        t_err = np.zeros((P, 6))
        t_jac = np.zeros((P, 6, 6))
        cam_c = np.full(self.n_cam, 1e3)
        cam_g = np.zeros((self.n_cam, 6))
        for slot_arm, k in enumerate(self.planned):
            task = self.tasks[k]
            Tg, Jg = task.geometry.gripper(frames[k])
            if task.target is not None:
                t_err[slot_arm, :3] = COLLISION_SCALE * (Tg[-1, :3, 3] - task.target[:3, 3])
                t_jac[slot_arm, :3] = COLLISION_SCALE * Jg[-1, :3]
                if not task.position_only:
                    e = log_so3(Tg[-1, :3, :3] @ task.target[:3, :3].T)
                    t_err[slot_arm, 3:] = ROTATION_SCALE * e
                    t_jac[slot_arm, 3:] = ROTATION_SCALE * _inverse_left_jacobian(e) @ Jg[-1, 3:]
            if T > 2:
                z6 = Tg[1:-1, :3, 2]
                v = self.camera - Tg[1:-1, :3, 3]
                v /= np.linalg.norm(v, axis=1, keepdims=True)
                rows = slice(slot_arm * (T - 2), (slot_arm + 1) * (T - 2))
                cam_c[rows] = CAMERA_SCALE * (np.einsum("ij,ij->i", z6, v) - self._cam_min[slot_arm])
                cam_g[rows] = CAMERA_SCALE * np.einsum("tji,tj->ti", Jg[1:-1, 3:], cross(z6, v))
        return t_err, t_jac, cam_c, cam_g

    def _worst_pairs(self, e: Array, smp: Sampling, slots: int) -> tuple[Array, Array, Array, Array]:
        """For each interval, its ``slots`` worst (sample, pair) entries: (sample, pair, clearance,
        fraction along the interval), interval-major.

        e (S, P) is each pair's clearance beyond its requirement at each sample. The worst
        entries may be several samples of one pair: a jaw crossing a wall is held back along
        its whole passage, not only where it is deepest now.
        """
        ei = e[smp.interval_samples]  # (T-1, k+1, P)
        n_int, width, n_pairs = ei.shape
        flat = ei.reshape(n_int, width * n_pairs)
        take = min(slots, flat.shape[1])
        order = (
            np.argpartition(flat, take - 1, axis=1)[:, :take]
            if take < flat.shape[1]
            else np.tile(np.arange(take), (n_int, 1))
        )
        if take < slots:  # fewer entries than slots: repeat the worst (harmless duplicates)
            order = np.concatenate([order, np.repeat(order[:, :1], slots - take, axis=1)], axis=1)
        i = np.repeat(np.arange(n_int), slots)
        within, p = np.divmod(order.ravel(), n_pairs)
        j = smp.interval_samples[i, within]
        tau = within / (width - 1)  # along the row's own interval (its last sample is the next one's first)
        return j, p, flat[i, order.ravel()], tau

    def _fill(
        self,
        coll_d: Array,
        coll_g: Array,
        rows: Array,
        ebest: Array,
        grads: list[Array],
        tau: Array,
        cfg: PlanningConfig,
    ) -> None:
        """Write collision rows: clearance and, per planned arm, its gradient split over the
        interval's two waypoints (the first interval's start is not a variable)."""
        near = ebest <= cfg.check_distance_m
        coll_d[rows] = np.where(near, COLLISION_SCALE * ebest, 1e3)
        interval = self._row_interval[rows]
        col = 0
        out = np.zeros((len(rows), self.coll_width))
        for g in grads:
            g = np.where(near[:, None], g, 0.0)
            lead = interval >= 1
            out[:, col : col + 6] = np.where(lead[:, None], (1.0 - tau)[:, None] * g, tau[:, None] * g)
            out[:, col + 6 : col + 12] = np.where(lead[:, None], tau[:, None] * g, 0.0)
            col += 12
        # Rows of the first interval hold 6 columns per arm, not 12: pack them.
        lead = interval >= 1
        if (~lead).any() and len(grads) == 2:
            out[~lead, 6:12] = out[~lead, 12:18]
            out[~lead, 12:] = 0.0
        coll_g[rows] = COLLISION_SCALE * out

    def _env_distances(
        self, task: ArmTask, a: Array, b: Array, reach: float | None = None
    ) -> tuple[Array, Array, Array, list[str]]:
        """Axis distances (S, C, O), closest fractions s, normals (S, C, O, 3) to the surface and boxes."""
        S, C = a.shape[:2]
        relief = next((o.field for o in self.obstacles if isinstance(o, Relief)), None)
        obstacles = [o for o in self.obstacles if o.name not in task.ignore and not isinstance(o, Relief)]
        names = [SURFACE] + [o.name for o in obstacles]
        n_obj = len(names)
        d = np.full((S, C, n_obj), np.inf)
        s = np.zeros((S, C, n_obj))
        n = np.zeros((S, C, n_obj, 3))
        A, B = a.reshape(-1, 3), b.reshape(-1, 3)
        dz, sz, nz = segment_plane_z(A, B) if relief is None else relief.segment_clearance(A, B)
        d[:, :, 0], s[:, :, 0], n[:, :, 0] = dz.reshape(S, C), sz.reshape(S, C), nz.reshape(S, C, 3)
        if obstacles:
            centre = np.array([o.centre for o in obstacles])  # (O', 3)
            R = np.array([o.R for o in obstacles])
            half = np.array([o.half for o in obstacles])
            # Lower bound: the gap between the segment's and the box's boxes, in the box's frame.
            al = np.einsum("oji,koj->koi", R, A[:, None, :] - centre[None])
            bl = np.einsum("oji,koj->koi", R, B[:, None, :] - centre[None])
            gap = np.maximum(np.minimum(al, bl) - half[None], -half[None] - np.maximum(al, bl))
            bound = np.linalg.norm(np.maximum(gap, 0.0), axis=2)  # (S*C, O')
            seg, obj = np.nonzero(bound < (self.cfg.check_distance_m + 0.005 if reach is None else reach))
            if len(seg):
                dd, ss, nn = segment_box(A[seg], B[seg], centre[obj], R[obj], half[obj])
                jj, cc = np.divmod(seg, C)
                d[jj, cc, obj + 1], s[jj, cc, obj + 1], n[jj, cc, obj + 1] = dd, ss, nn
        return d, s, n, names

    def _camera_requirement(self) -> Array:
        """Facing (cosine) required per planned arm: the cone, or what its start and target allow."""
        need = np.cos(np.deg2rad(self.cfg.camera_cone_deg))
        out = []
        for k in self.planned:
            Tg = self._ends_geometry()[k][0][:, 5]  # gripper frames at start and goal
            worst = need
            for T in Tg:
                v = self.camera - T[:3, 3]
                worst = min(worst, float(T[:3, 2] @ v / np.linalg.norm(v)))
            out.append(worst - 0.02)
        return np.array(out)


def _inverse_left_jacobian(phi: Array) -> Array:
    """d log(exp(w) R) / dw at log(R) = phi: how a world-frame rotation moves a rotation vector."""
    theta = float(np.linalg.norm(phi))
    K = skew(phi)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 12.0
    c = 1.0 / theta**2 - (1.0 + np.cos(theta)) / (2.0 * theta * np.sin(theta))
    return np.eye(3) - 0.5 * K + c * K @ K
