"""Sequential convex optimisation as in trajopt (Schulman et al. 2013/2014), with OSQP.

Constraints enter as l1 penalties (slack variables) on a convex model of the problem around
the current waypoints; an L-infinity trust region around them grows when the true merit
improves as the model predicted and shrinks when it does not; when the model can improve no
more, the penalty is raised tenfold until the constraints hold or the rounds run out. Joint
limits and step limits are hard bounds. The QP has the same sparsity at every iteration, so
OSQP is set up once per plan and then only given new numbers, warm-started from the last solution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from autonomy.geometry import Array
from autonomy.kinematics import JointLimits
from autonomy.planning.problem import COLLISION_SCALE, JOINT_WEIGHT, ROTATION_SCALE, Problem
from autonomy.planning.task import Linearization

IMPROVE_RATIO = 0.25  # accept a step when the merit fell by at least this share of what the model promised
TRUST_SHRINK, TRUST_EXPAND = 0.2, 1.5
TRUST_INIT, TRUST_MIN, TRUST_MAX = 0.2, 1e-4, 0.5  # rad (insertion: a tenth, in m)
MIN_MODEL_IMPROVE = 1e-5
MIN_MODEL_IMPROVE_FRAC = 0.02  # stop polishing smoothness when the model promises under 2%
PENALTY_INIT, PENALTY_GROWTH = 1.0, 10.0
INF = 1e30  # what OSQP takes for infinity
SLACK_CURVATURE = 1e-2
QP_POLISH = False  # polishing costs a factorisation per solve; the true evaluation after each step decides
QP_MAX_ITER = 1000  # bounds the time of a step; the iterate reached is judged as any other
QP_EPS = 1e-2  # OSQP tolerance: SCO's ratio test tolerates inexact steps; limits are projected after
BOUND_TIGHTEN = 2e-3  # rad (insertion: m) inside the joint limits


@dataclass
class SCOResult:
    """Waypoints per arm (T, 6), whether the constraints hold, and what it took."""

    X: list[Array]
    ok: bool
    reason: str
    iterations: int
    qp_solves: int
    final: Linearization
    qp_seconds: float
    eval_seconds: float


def holds(problem: Problem, lin: Linearization) -> tuple[bool, str]:
    """Whether a linearisation's constraints are met to tolerance, else what is violated."""
    cfg = problem.cfg
    for k, task in enumerate(t for t in problem.tasks if t.planned):
        if task.target is None:
            continue
        pos = float(np.linalg.norm(lin.target_err[k, :3])) / COLLISION_SCALE
        rot = float(np.linalg.norm(lin.target_err[k, 3:])) / ROTATION_SCALE
        if pos > cfg.position_tol_m:
            return False, f"{task.geometry.arm} arm misses its target by {pos * 1e3:.2f} mm"
        if rot > np.deg2rad(cfg.rotation_tol_deg):
            return False, f"{task.geometry.arm} arm's orientation is off by {np.degrees(rot):.2f} deg"
    if lin.clearance_slack < -problem.cfg.buffer_m:  # the buffer may be eaten into, not the margin
        return False, f"clearance {-lin.clearance_slack * 1e3:.2f} mm short of the margin ({lin.worst})"
    if lin.cam_c.size and float(lin.cam_c.min()) < -0.05:
        return False, "the jaw marks turn away from the cameras"
    return True, ""


def optimise(
    problem: Problem,
    X0: list[Array],
    limits: JointLimits | None = None,
    first: Linearization | None = None,
    rounds: int | None = None,
    iterations_per_round: int | None = None,
) -> SCOResult:
    """Run SCO from waypoints X0 (per arm, (T, 6), first row the start); ``first``: X0 evaluated
    already; ``rounds`` and ``iterations_per_round`` override the configured budget."""
    limits = limits or JointLimits()
    t_eval = time.perf_counter()
    lin = first if first is not None else problem.linearize(X0, model=False)
    eval_s = time.perf_counter() - t_eval
    ok, why = holds(problem, lin)
    if ok:  # the straight line already does: nothing to optimise
        return SCOResult(X0, True, "", 0, 0, lin, 0.0, eval_s)
    lin = problem.linearize(X0)
    qp = _QP(problem, limits)
    x = problem.pack(X0)
    mu = PENALTY_INIT
    trust = TRUST_INIT
    iterations = solves = 0
    qp_s = 0.0
    for _round in range(rounds or problem.cfg.max_penalty_rounds):
        merit = lin.smoothness + mu * lin.violation()
        for _ in range(iterations_per_round or problem.cfg.max_iterations):
            iterations += 1
            improved = False
            while trust >= TRUST_MIN:
                t0 = time.perf_counter()
                x_new, model = qp.solve(lin, x, trust, mu)
                qp_s += time.perf_counter() - t0
                solves += 1
                if x_new is None:
                    trust *= TRUST_SHRINK
                    continue
                predicted = merit - model
                if predicted < max(MIN_MODEL_IMPROVE, MIN_MODEL_IMPROVE_FRAC * merit):
                    break  # the model sees little better: converged at this penalty
                t0 = time.perf_counter()
                X_new = problem.unpack(x_new)
                lin_new = problem.linearize(X_new)
                eval_s += time.perf_counter() - t0
                merit_new = lin_new.smoothness + mu * lin_new.violation()
                if merit - merit_new > IMPROVE_RATIO * predicted:
                    x, lin, merit = x_new, lin_new, merit_new
                    trust = min(trust * TRUST_EXPAND, TRUST_MAX)
                    improved = True
                    break
                trust *= TRUST_SHRINK
            if not improved:
                break
            if holds(problem, lin)[0]:
                break  # a plan that keeps every constraint: smoothing it further costs replanning time
        ok, why = holds(problem, lin)
        if ok:
            break
        mu *= PENALTY_GROWTH
        trust = max(trust, TRUST_INIT * 0.5)
    X0 = problem.unpack(x)
    X = _project(problem, X0, limits)
    if any(float(np.abs(a - b).max()) > 0.0 for a, b in zip(X, X0)):
        lin = problem.linearize(X, model=False)
        ok, why = holds(problem, lin)
    return SCOResult(X, ok, why, iterations, solves, lin, qp_s, eval_s)


def _project(problem: Problem, X: list[Array], limits: JointLimits) -> list[Array]:
    """Waypoints clipped into the joint limits and the step limits (what the QP's tolerance left)."""
    cfg = problem.cfg
    step = np.array(cfg.step_limits())
    out = []
    for task, Xa in zip(problem.tasks, X):
        if not task.planned:
            out.append(Xa)
            continue
        Y = Xa.copy()
        lim = task.limits_or(limits)
        for t in range(1, len(Y)):
            Y[t] = np.clip(np.clip(Y[t], Y[t - 1] - step, Y[t - 1] + step), lim.lo(), lim.hi())
        if task.target is not None and not task.position_only:
            # The last waypoint is pinned to the goal: bring the others to it, backwards.
            Y[-1] = Xa[-1]
            for t in range(len(Y) - 2, 0, -1):
                Y[t] = np.clip(Y[t], Y[t + 1] - step, Y[t + 1] + step)
        out.append(Y)
    return out


class _QP:
    """The QP of one SCO step, with the fixed sparsity of ``Problem`` and OSQP set up once per plan."""

    def __init__(self, problem: Problem, limits: JointLimits) -> None:
        self.p = problem
        self.P, self.c, self.const = problem.cost_matrices()
        n, m = problem.n, problem.m
        # A little curvature on the slacks: an l1 penalty alone makes the QP an LP in them,
        # on which ADMM crawls; this costs a hair of exactness that the penalty rounds recover.
        reg = np.zeros(n)
        reg[problem.n_q :] = SLACK_CURVATURE
        self.P = self.P + sp.diags(reg, format="csc")
        T = problem.T
        n_planned = len(problem.planned)
        # Bounds a little inside the true ones: OSQP meets constraints to its tolerance only.
        lims = [problem.tasks[k].limits_or(limits) for k in problem.planned]
        self.lo_q = np.concatenate([np.tile(lim.lo() + BOUND_TIGHTEN, T - 1) for lim in lims])
        self.hi_q = np.concatenate([np.tile(lim.hi() - BOUND_TIGHTEN, T - 1) for lim in lims])
        cfg = problem.cfg
        step = np.array(cfg.step_limits()) * 0.99
        self.trust_scale = np.tile(1.0 / JOINT_WEIGHT, n_planned * (T - 1))
        pinned: list[int] = []
        for a, k in enumerate(problem.planned):
            task = problem.tasks[k]
            if task.target is not None and not task.position_only:
                i = problem.q_index(a, T - 1)
                pinned.extend(range(i, i + 6))
        self.pinned = np.array(pinned, dtype=int)
        # Constant parts of A and of the bounds (variable bounds and step rows).
        vals = [np.ones(n)]
        step_l, step_u = [], []
        for k in problem.planned:
            q0 = problem.tasks[k].q_start
            for t in range(1, T):
                for d in range(6):
                    if t == 1:
                        vals.append(np.array([1.0]))
                        step_l.append(q0[d] - step[d])
                        step_u.append(q0[d] + step[d])
                    else:
                        vals.append(np.array([1.0, -1.0]))
                        step_l.append(-step[d])
                        step_u.append(step[d])
        self.fixed_vals = np.concatenate(vals)
        self.step_l, self.step_u = np.array(step_l), np.array(step_u)
        # A solver of its own for each plan: one reused across plans carries their state (rho,
        # factorisation) into the next, and then a plan depends on the plans made before it.
        self.solver = osqp.OSQP()
        A = problem.A_pattern.copy()
        A.data = np.ones_like(A.data)  # placeholder numbers with the final pattern
        self.solver.setup(
            P=sp.triu(self.P, format="csc"),
            q=self.c,
            A=A,
            l=np.full(m, -np.inf),
            u=np.full(m, np.inf),
            verbose=False,
            eps_abs=QP_EPS,
            eps_rel=QP_EPS,
            max_iter=QP_MAX_ITER,
            polishing=QP_POLISH,
            warm_starting=True,
            adaptive_rho=True,
        )

    def solve(self, lin: Linearization, x: Array, trust: float, mu: float) -> tuple[Array | None, float]:
        """One QP: the new variables and the model merit there (None when the solver failed)."""
        p = self.p
        T = p.T
        vals = [self.fixed_vals]
        l_parts = []
        u_parts = []
        # Variable bounds: trust region within joint limits; slacks >= 0.
        xq = x[: p.n_q]
        lo = np.minimum(np.maximum(self.lo_q, xq - trust * self.trust_scale), xq)
        hi = np.maximum(np.minimum(self.hi_q, xq + trust * self.trust_scale), xq)
        # A full-pose target pins the last waypoint to its inverse kinematics (it starts there).
        lo[self.pinned], hi[self.pinned] = xq[self.pinned], xq[self.pinned]
        l_parts += [lo, np.zeros(p.n - p.n_q), self.step_l]
        u_parts += [hi, np.full(p.n - p.n_q, np.inf), self.step_u]
        # Target rows.
        tl, tu = [], []
        for a, k in enumerate(p.planned):
            task = p.tasks[k]
            i = p.q_index(a, T - 1)
            qT = x[i : i + 6]
            J, e = lin.target_jac[a], lin.target_err[a]
            active = np.ones(6, bool) if task.target is not None else np.zeros(6, bool)
            if task.position_only:
                active[3:] = False
            rhs = J @ qT - e
            for side in (0, 1):
                for d in range(6):
                    vals.append(np.concatenate([J[d], [-1.0 if side == 0 else 1.0]]) * (1.0 if active[d] else 0.0))
                    if not active[d]:
                        tl.append(-np.inf)
                        tu.append(np.inf)
                    elif side == 0:
                        tl.append(-np.inf)
                        tu.append(rhs[d])
                    else:
                        tl.append(rhs[d])
                        tu.append(np.inf)
        l_parts.append(np.array(tl))
        u_parts.append(np.array(tu))
        # Collision rows: d + g.(x - x_k) + s >= 0.
        cl = np.empty(len(p.coll_cols))
        for r, cols in enumerate(p.coll_cols):
            g = lin.coll_g[r, : len(cols)]
            vals.append(np.concatenate([g, [1.0]]))
            cl[r] = float(g @ x[cols]) - lin.coll_d[r]
        l_parts.append(cl)
        u_parts.append(np.full(len(cl), np.inf))
        # Camera rows: c + g.(q_t - q_t,k) + s >= 0.
        ml = np.empty(p.n_cam)
        for a in range(len(p.planned)):
            for t in range(1, T - 1):
                r = a * (T - 2) + (t - 1)
                i = p.q_index(a, t)
                g = lin.cam_g[r]
                vals.append(np.concatenate([g, [1.0]]))
                ml[r] = float(g @ x[i : i + 6]) - lin.cam_c[r]
        l_parts.append(ml)
        u_parts.append(np.full(p.n_cam, np.inf))
        entries = np.concatenate(vals)
        c = self.c.copy()
        c[p.n_q :] = mu
        lo, hi = np.clip(np.concatenate(l_parts), -INF, INF), np.clip(np.concatenate(u_parts), -INF, INF)
        self.solver.update(q=c, l=lo, u=hi, Ax=entries[p.csc_perm])
        res = self.solver.solve(raise_error=False)
        if res.info.status not in ("solved", "solved inaccurate", "maximum iterations reached"):
            return None, np.inf
        # An iterate cut off at QP_MAX_ITER is still a candidate step: inside its box (the
        # trust region within the joint limits, slacks >= 0) it is judged, as any step, by the
        # true merit there. Refusing it shrank the trust region for nothing (a fifth of steps).
        xn = np.clip(np.asarray(res.x), lo[: p.n], hi[: p.n])
        model = 0.5 * float(xn @ (self.P @ xn)) + float(self.c @ xn) + self.const + mu * float(xn[p.n_q :].sum())
        return xn, model
