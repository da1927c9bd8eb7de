"""Trajectory optimisation: kinematics, distances and gradients against independent references,
the QP against cvxpy, and plans checked by fcl continuous collision."""

import cvxpy as cp
import fcl
import numpy as np
import pytest

from autonomy.config import PlanningConfig, SimConfig
from autonomy.geometry import invert
from autonomy.kinematics import GRASP_OPEN, Capsule, JointLimits, capsules, fk, jacobian, reach_grasp
from autonomy.planning.arm_model import ArmGeometry
from autonomy.planning.collision import segment_box, segment_segment
from autonomy.planning.planner import goal_joints, plan, straight_line
from autonomy.planning.problem import Problem
from autonomy.planning.sco import _QP, QP_EPS, QP_MAX_ITER
from autonomy.planning.task import ArmTask
from autonomy.scene import nominal_mount
from autonomy.sim.contact import _fcl_capsule
from autonomy.sim.scene_gen import generate_scene
from autonomy.sim.world import home_joints
from bench.planning import CAMERA, KINDS, goals_apart, independent_check, make_problem, obstacles

CFG = SimConfig()
RNG = np.random.default_rng(5)


def geometry(arm="left"):
    return ArmGeometry(arm, nominal_mount(CFG.rig, arm), GRASP_OPEN)


def random_q(rng, n=1):
    lo, hi = JointLimits().lo(), JointLimits().hi()
    return lo + (hi - lo) * rng.uniform(0.1, 0.9, (n, 6))


@pytest.mark.parametrize("arm", ["left", "right"])
def test_batched_kinematics_match_the_arm_model(arm):
    g = geometry(arm)
    Q = random_q(RNG, 5)
    F = g.world_frames(Q)
    a, b = g.capsules(F)
    T, J = g.gripper(F)
    for k, q in enumerate(Q):
        np.testing.assert_allclose(T[k], g.T_world_rcm @ fk(q, arm), atol=1e-12)
        Jr = jacobian(q, arm)
        R = g.T_world_rcm[:3, :3]
        np.testing.assert_allclose(J[k, :3], R @ Jr[:3], atol=1e-12)
        np.testing.assert_allclose(J[k, 3:], R @ Jr[3:], atol=1e-12)
        for c, cap in enumerate(capsules(g.T_world_rcm, q, arm, GRASP_OPEN)):
            np.testing.assert_allclose(a[k, c], cap.a, atol=1e-12)
            np.testing.assert_allclose(b[k, c], cap.b, atol=1e-12)


def test_capsule_point_jacobians_match_finite_differences():
    g = geometry()
    q = random_q(RNG)[0]
    F = g.world_frames(q[None])
    a, b = g.capsules(F)
    h = 1e-7
    for c in range(4):
        for s in (0.0, 0.3, 1.0):
            J = g.capsule_point_jacobian(F, a[:, c], b[:, c], np.array([s]), np.array([c]))[0]
            num = np.zeros((3, 6))
            for i in range(6):
                dq = np.zeros(6)
                dq[i] = h
                a2, b2 = g.capsules(g.world_frames((q + dq)[None]))
                p0 = a[0, c] + s * (b[0, c] - a[0, c])
                num[:, i] = (a2[0, c] + s * (b2[0, c] - a2[0, c]) - p0) / h
            np.testing.assert_allclose(J, num, atol=1e-5)


def _fcl_distance(o1, o2):
    return fcl.distance(o1, o2, fcl.DistanceRequest(), fcl.DistanceResult())


def test_segment_distances_agree_with_fcl():
    rng = np.random.default_rng(2)
    n = 60
    a1, b1 = rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(-0.02, 0.02, (n, 3))
    a2, b2 = rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(-0.02, 0.02, (n, 3))
    d, _, _, _ = segment_segment(a1, b1, a2, b2)
    r = 0.001
    for k in range(n):
        ref = _fcl_distance(_fcl_capsule(Capsule("a", a1[k], b1[k], r)), _fcl_capsule(Capsule("b", a2[k], b2[k], r)))
        if ref > 0:  # fcl reports apart distances; overlap gives a negative or zero value
            assert d[k] - 2 * r == pytest.approx(ref, abs=2e-6)


def test_segment_box_distance_agrees_with_fcl_and_is_negative_inside():
    rng = np.random.default_rng(3)
    n = 60
    centre = rng.uniform(-0.01, 0.01, (n, 3))
    half = rng.uniform(0.002, 0.01, (n, 3))
    ang = rng.uniform(0, np.pi, n)
    R = np.array([[[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]] for t in ang])
    a, b = rng.uniform(-0.04, 0.04, (n, 3)), rng.uniform(-0.04, 0.04, (n, 3))
    d, s, _ = segment_box(a, b, centre, R, half)
    for k in range(n):
        box = fcl.CollisionObject(fcl.Box(*(2 * half[k])), fcl.Transform(R[k], centre[k]))
        ref = _fcl_distance(_fcl_capsule(Capsule("a", a[k], b[k], 1e-9)), box)
        if ref > 1e-6:
            assert d[k] == pytest.approx(ref, abs=2e-5)
        else:
            assert d[k] <= 1e-6
    # A segment through a box's centre is inside by the smallest half extent.
    d, _, n_ = segment_box(
        np.array([[-0.05, 0.0, 0.0]]),
        np.array([[0.05, 0.0, 0.0]]),
        np.zeros((1, 3)),
        np.eye(3)[None],
        np.array([[0.2, 0.003, 0.01]]),
    )
    assert d[0] == pytest.approx(-0.003, abs=1e-6)


def test_the_independent_check_sees_between_waypoints():
    """Start and goal both clear of the wall, the jaws pass through it in between: flagged."""
    tasks, walls = _wall_task()
    q1 = goal_joints(tasks[0], JointLimits())[0]
    path = np.vstack([tasks[0].q_start, q1])
    cfg = PlanningConfig(max_step_rad=10.0, max_step_insertion_m=1.0)
    assert any("wall" in p for p in independent_check(tasks, {"left": path}, walls, cfg))
    assert not any("wall" in p for p in independent_check(tasks, {"left": path[:1].repeat(2, axis=0)}, walls, cfg))


def _wall_task():
    """Left jaws beside the receptacle, target inside it: the straight line hits the wall."""
    arm = "left"
    T = nominal_mount(CFG.rig, arm)
    s = reach_grasp(arm, T, -0.02, 0.002, np.pi / 2, 0.004)
    t = reach_grasp(arm, T, -0.02, -0.06, np.pi / 2, 0.006, s[1])
    scene = generate_scene(CFG.scene, 0)
    walls = [b for b in obstacles(scene) if b.name.startswith("wall")]
    return [ArmTask(geometry(arm), s[1], t[0])], walls


def _pair_distance(pr, X, kind, j, p):
    """One pair's distance at one sample, without motion pads (the model holds those constant)."""
    geo = pr._geometry(X, pr.smp, padded=False)
    if kind >= 0:
        d, _, _, _ = pr._env(kind, geo[kind][1], geo[kind][2], geo[kind][3])
        return d.reshape(len(d), -1)[j, p]
    return pr._arm_distances(geo)[0][j, p]


@pytest.mark.parametrize("which", ["wall", "arms"])
def test_collision_rows_match_finite_differences(which):
    if which == "wall":
        tasks, boxes = _wall_task()
    else:
        tasks, boxes = make_problem("adjacent", 4)
    init = [straight_line(t.q_start, goal_joints(t, JointLimits())[0], 10) for t in tasks]
    pr = Problem(tasks, boxes, PlanningConfig(), init, CAMERA)
    lin = pr.linearize(init)
    x = pr.pack(init)
    want = 0 if which == "wall" else -1
    rows = [r for r in range(len(lin.coll_d)) if lin.coll_source[r, 0] == want and lin.coll_d[r] < 1e3]
    rows = [r for r in rows if np.abs(lin.coll_g[r]).max() > 1e-3][:5]
    assert rows
    h = 1e-7
    for r in rows:
        kind, j, p = lin.coll_source[r]
        cols = pr.coll_cols[r]
        g = lin.coll_g[r, : len(cols)] / 1e3  # the QP holds distances in mm
        d0 = _pair_distance(pr, init, kind, j, p)
        num = np.zeros(len(cols))
        for i, c in enumerate(cols):
            xp = x.copy()
            xp[c] += h
            num[i] = (_pair_distance(pr, pr.unpack(xp), kind, j, p) - d0) / h
        np.testing.assert_allclose(g, num, atol=2e-4 * max(1.0, np.abs(num).max()))


def test_target_rows_match_finite_differences():
    tasks, walls = _wall_task()
    init = [straight_line(tasks[0].q_start, goal_joints(tasks[0], JointLimits())[0], 10)]
    init[0][-1] += 0.01  # off target
    pr = Problem(tasks, walls, PlanningConfig(), init, CAMERA)
    lin = pr.linearize(init)
    h = 1e-7
    for i in range(6):
        X = [init[0].copy()]
        X[0][-1, i] += h
        num = (pr.linearize(X, model=False).target_err[0] - lin.target_err[0]) / h
        np.testing.assert_allclose(lin.target_jac[0][:, i], num, atol=1e-3 * max(1.0, np.abs(num).max()))


def _spy_updates(qp: _QP) -> dict:
    """What the QP gives OSQP at its next updates (its numbers, by keyword), kept as they pass."""
    captured: dict = {}
    update = qp.solver.update

    def spy(**kw):
        captured.update(kw)
        update(**kw)

    qp.solver.update = spy
    return captured


def test_qp_step_matches_cvxpy():
    tasks, walls = _wall_task()
    init = [straight_line(tasks[0].q_start, goal_joints(tasks[0], JointLimits())[0], 10)]
    pr = Problem(tasks, walls, PlanningConfig(), init, CAMERA)
    lin = pr.linearize(init)
    qp = _QP(pr, JointLimits())
    qp.solver.update_settings(eps_abs=1e-5, eps_rel=1e-5, max_iter=50000)  # the planner runs looser
    x0 = pr.pack(init)
    captured = _spy_updates(qp)
    try:
        xn, model = qp.solve(lin, x0, 0.05, 10.0)
    finally:
        qp.solver.update_settings(
            eps_abs=QP_EPS, eps_rel=QP_EPS, max_iter=QP_MAX_ITER
        )  # the solver is shared by problems of this shape
    assert xn is not None
    A = pr.A_pattern.copy()
    A.data = captured["Ax"]
    lo, hi = captured["l"], captured["u"]
    x = cp.Variable(pr.n)
    P = qp.P.toarray()
    finite_l, finite_u = lo > -1e29, hi < 1e29
    cons = [A[finite_l] @ x >= lo[finite_l], A[finite_u] @ x <= hi[finite_u]]
    obj = cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(P)) + captured["q"] @ x)
    cp.Problem(obj, cons).solve(solver=cp.CLARABEL)
    ref = 0.5 * x.value @ P @ x.value + captured["q"] @ x.value + qp.const
    assert model == pytest.approx(ref, rel=2e-3, abs=2e-3)


def test_a_qp_cut_off_at_its_iteration_cap_still_offers_a_step_inside_its_box():
    """OSQP stopped after a few iterations: its iterate is returned (SCO's ratio test judges it),
    inside the trust region, the joint limits and slacks >= 0 that the QP was given."""
    tasks, walls = _wall_task()
    init = [straight_line(tasks[0].q_start, goal_joints(tasks[0], JointLimits())[0], 10)]
    pr = Problem(tasks, walls, PlanningConfig(), init, CAMERA)
    lin = pr.linearize(init)
    qp = _QP(pr, JointLimits())
    qp.solver.update_settings(max_iter=3)
    captured = _spy_updates(qp)
    solve = qp.solver.solve
    statuses = []

    def solve_spy(**kw):
        res = solve(**kw)
        statuses.append(res.info.status)
        return res

    qp.solver.solve = solve_spy
    x0 = pr.pack(init)
    xn, model = qp.solve(lin, x0, 0.05, 10.0)
    assert statuses == ["maximum iterations reached"]  # the cap was what stopped it
    assert xn is not None and np.isfinite(model)
    lo, hi = captured["l"][: pr.n], captured["u"][: pr.n]
    assert np.all(xn >= lo) and np.all(xn <= hi)
    assert np.all(np.abs(xn[: pr.n_q] - x0[: pr.n_q]) <= 0.05 * qp.trust_scale + 1e-12)
    assert np.all(xn[pr.n_q :] >= 0.0)


def test_a_plan_goes_over_the_wall_the_straight_line_hits():
    tasks, walls = _wall_task()
    init = [straight_line(tasks[0].q_start, goal_joints(tasks[0], JointLimits())[0], 10)]
    cfg = PlanningConfig()
    assert independent_check(tasks, {"left": init[0]}, walls, cfg)  # the straight line collides
    result = plan(tasks, walls, cfg, CAMERA)
    assert result.ok, result.reason
    assert independent_check(tasks, result.paths, walls, cfg) == []


def test_arms_that_must_pass_each_other():
    """Crossing moves from the benchmark suite whose straight lines collide: both planners
    bring them through without a violation under the independent check."""
    cfg = PlanningConfig()
    found = 0
    seed = 0
    while found < 2 and seed < 400:
        p = make_problem("crossing", seed)
        seed += 1
        if p is None or not goals_apart(p[0], cfg):
            continue
        tasks, boxes = p
        init = {t.geometry.arm: straight_line(t.q_start, goal_joints(t, JointLimits())[0], 10) for t in tasks}
        issues = independent_check(tasks, init, boxes, cfg)
        if not any("left." in i and "right." in i for i in issues):
            continue
        found += 1
        for mode in ("centralized", "decentralized"):
            result = plan(tasks, boxes, cfg, CAMERA, mode=mode)
            assert result.ok, (mode, result.reason)
            assert independent_check(tasks, result.paths, boxes, cfg) == []
    assert found == 2


def test_an_unreachable_target_is_reported_as_such():
    arm = "left"
    T = nominal_mount(CFG.rig, arm)
    q0 = home_joints(arm, CFG)
    far = T @ fk(q0, arm)
    far[:3, 3] += [0.3, 0.0, 0.0]  # 30 cm out: beyond the joint limits
    result = plan([ArmTask(geometry(arm), q0, far)], [], PlanningConfig(), CAMERA)
    assert result.status == "unreachable" and "limits" in result.reason or "reach" in result.reason


def test_targets_inside_the_margin_of_each_other_conflict():
    q = {arm: home_joints(arm, CFG) for arm in ("left", "right")}
    x, y, z = 0.0, 0.02, 0.01
    tasks = []
    for arm in ("left", "right"):
        T = nominal_mount(CFG.rig, arm)
        found = reach_grasp(arm, T, x, y, np.pi / 2, z)
        tasks.append(ArmTask(geometry(arm), q[arm], found[0]))
    result = plan(tasks, [], PlanningConfig(), CAMERA)
    assert result.status == "unreachable" and "apart" in result.reason


def test_a_target_inside_the_surface_is_unreachable():
    arm = "left"
    T = nominal_mount(CFG.rig, arm)
    q0 = home_joints(arm, CFG)
    found = reach_grasp(arm, T, -0.03, 0.03, np.pi / 2, -0.004)  # finger tips 4 mm below the surface
    result = plan([ArmTask(geometry(arm), q0, found[0])], [], PlanningConfig(), CAMERA)
    assert result.status == "unreachable" and "inside the worksurface" in result.reason, result.reason


def test_an_arm_standing_still_is_an_obstacle_for_a_move_of_any_length():
    q = {arm: home_joints(arm, CFG) for arm in ("left", "right")}
    T = nominal_mount(CFG.rig, "left")
    target, q_goal = reach_grasp("left", T, 0.04, -0.05, 0.0, 0.03, q["left"])
    cfg = PlanningConfig(max_step_rad=0.05, max_step_insertion_m=0.004)  # small steps: many waypoints
    need = int(np.ceil(np.max(np.abs(q_goal - q["left"]) / np.array(cfg.step_limits(0.98))))) + 1
    assert need > cfg.waypoints  # longer than the standing arm's path
    still = ArmTask(geometry("right"), q["right"], path=np.repeat(q["right"][None], cfg.waypoints, 0))
    result = plan([ArmTask(geometry("left"), q["left"], target), still], [], cfg, CAMERA)
    assert result.ok, result.reason
    np.testing.assert_allclose(result.paths["right"], q["right"][None].repeat(len(result.paths["left"]), 0))
    assert independent_check([ArmTask(geometry("left"), q["left"], target), still], result.paths, [], cfg) == []


def test_bad_input_is_refused_with_a_reason():
    q = home_joints("left", CFG)
    bad = q.copy()
    bad[2] = 2.0  # insertion far beyond its limit
    assert plan([ArmTask(geometry(), bad, invert(np.eye(4)))], [], PlanningConfig(), CAMERA).status == "invalid"
    assert plan([], [], PlanningConfig(), CAMERA).status == "invalid"


@pytest.mark.slow
def test_suite_plans_pass_the_independent_check():
    cfg = PlanningConfig()
    valid = done = 0
    for k in range(60):
        p = make_problem(KINDS[k % len(KINDS)], 7000 + k)
        if p is None or not goals_apart(p[0], cfg):
            continue
        valid += 1
        tasks, boxes = p
        result = plan(tasks, boxes, cfg, CAMERA)
        if result.ok:
            done += 1
            assert independent_check(tasks, result.paths, boxes, cfg) == []
    assert valid >= 20 and done >= 0.9 * valid


def test_a_plan_does_not_depend_on_the_plans_made_before_it():
    """The QP solver is set up once per problem shape and reused; each plan starts it afresh."""
    cfg = PlanningConfig()
    problems = [p for k in range(24) if (p := make_problem(KINDS[k % len(KINDS)], 9100 + k)) is not None]
    worked = [(t, b) for t, b in problems if plan(t, b, cfg, CAMERA).iterations > 0]  # ones the QP works on
    assert len(worked) >= 3
    first = [plan(t, b, cfg, CAMERA) for t, b in worked]
    again = [plan(t, b, cfg, CAMERA) for t, b in reversed(worked)][::-1]  # after other plans of the same shape
    for a, b in zip(first, again):
        assert a.status == b.status
        for arm in a.paths:  # the same to rounding (a refactorisation may differ in the last bit)
            np.testing.assert_allclose(a.paths[arm], b.paths[arm], rtol=0, atol=1e-9)


@pytest.mark.parametrize(("kind", "seed"), [("edge", 1000000168), ("crossing", 317)])
def test_a_plan_the_camera_cone_forbids_is_made_within_the_wider_fallback_cone(kind, seed):
    """Two suite problems (one held-out) with no plan that keeps the jaw marks within the 80 deg
    cone: without a fallback they fail on the marks; with it (120 deg) the plan holds every other
    constraint under the independent fcl check, says which cone it kept, and the marks face the
    cameras at its ends as much as at the start and goal themselves."""
    tasks, boxes = make_problem(kind, seed)
    cfg = PlanningConfig()
    strict = plan(tasks, boxes, PlanningConfig(camera_fallback_deg=0.0), CAMERA)
    assert strict.status == "failed" and "marks" in strict.reason and strict.camera_cone_deg == 80.0
    wide = plan(tasks, boxes, cfg, CAMERA)
    assert wide.ok and wide.camera_cone_deg == 120.0 and wide.iterations > strict.iterations
    assert independent_check(tasks, wide.paths, boxes, cfg) == []

    def facing(T):
        v = CAMERA - T[:3, 3]
        return float(T[:3, 2] @ v / np.linalg.norm(v))

    for task in tasks:  # at rest at its goal, an arm's marks face the cameras as its target pose does
        goal = task.geometry.T_world_rcm @ fk(wide.paths[task.geometry.arm][-1], task.geometry.arm)
        assert np.allclose(goal[:3, 3], task.target[:3, 3], atol=1.5 * cfg.position_tol_m)
        assert facing(goal) == pytest.approx(facing(task.target), abs=0.01)
    narrower = plan(tasks, boxes, PlanningConfig(camera_fallback_deg=60.0), CAMERA)  # not wider: no second try
    assert narrower.status == "failed" and narrower.iterations == strict.iterations
    with pytest.raises(ValueError, match="camera_fallback_deg"):
        PlanningConfig(camera_fallback_deg=200.0)
