"""Statistics of the cable error model over the workspace (for the world benchmark and tests).

* raw error: how far the calculated pose (encoders, nominal kinematics and mount) is from the
  true pose, over grasp configurations spread over the workspace;
* error against travel: after the tip has moved d along a straight line, how far the error
  has changed since the start of the move, i.e. how wrong an estimate that was exact at the
  start would be without a new look. The paper's MPC replanned every 2.5 cm for this reason.
  The arm bases are taken as registered (the paper's bracket), so this is the cables' part.
"""

from __future__ import annotations

import numpy as np

from autonomy.config import CableConfig, RigConfig
from autonomy.geometry import invert, make, pose_error
from autonomy.kinematics import ARMS, ArmSide, JointLimits, fk, ik, random_grasp
from autonomy.scene import nominal_mount
from autonomy.sim.cables import CableErrorModel
from autonomy.sim.scene_gen import true_mounts

TRAVEL_CM = (2.5, 5.0, 10.0, 15.0)


def _model(rig: RigConfig, cfg: CableConfig, arm_index: int, trial: int) -> CableErrorModel:
    return CableErrorModel(
        cfg, np.random.default_rng([rig.seed, 21 + arm_index]), np.random.default_rng([trial, 31 + arm_index])
    )


def _tip_error(T_reg: np.ndarray, m: CableErrorModel, arm: ArmSide, q: np.ndarray) -> np.ndarray:
    """True minus calculated tip position [m], both through the registered mount."""
    return (T_reg @ fk(m.true_joints(q), arm))[:3, 3] - (T_reg @ fk(q, arm))[:3, 3]


def raw_errors(
    arms: tuple[ArmSide, ...] = ARMS,
    samples: int = 100,
    seed: int = 0,
    cfg: CableConfig | None = None,
    rig: RigConfig | None = None,
    registered: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and orientation [rad] errors of raw kinematics at random grasp configurations.

    With ``registered`` the calculated pose uses the true mount (bases registered), leaving
    only the cables' error; otherwise the nominal mount, as the robot's software has it.
    """
    cfg, rig = cfg or CableConfig(), rig or RigConfig()
    rng = np.random.default_rng([seed, 41])
    mounts = true_mounts(rig)
    pos: list[float] = []
    ang: list[float] = []
    for i, arm in enumerate(arms):
        T_nom = mounts[arm] if registered else nominal_mount(rig, arm)
        m = _model(rig, cfg, ARMS.index(arm), seed)
        while len(pos) < samples * (i + 1):
            _, q = random_grasp(arm, T_nom, rng)
            m.reset_backlash(q)
            m.update_motor(q)
            dp, dr = pose_error(T_nom @ fk(q, arm), mounts[arm] @ fk(m.true_joints(q), arm))
            pos.append(dp)
            ang.append(dr)
    return np.array(pos), np.array(ang)


def travel_errors(
    arms: tuple[ArmSide, ...] = ARMS,
    moves: int = 100,
    seed: int = 0,
    travel_cm: tuple[float, ...] = TRAVEL_CM,
    cfg: CableConfig | None = None,
    rig: RigConfig | None = None,
) -> dict[float, float]:
    """Mean change [m] of the tip position error after each travel distance along straight moves."""
    cfg, rig = cfg or CableConfig(), rig or RigConfig()
    rng = np.random.default_rng([seed, 43])
    limits = JointLimits()
    mounts = true_mounts(rig)
    changes: dict[float, list[float]] = {d: [] for d in travel_cm}
    for arm in arms:
        T_reg = mounts[arm]
        m = _model(rig, cfg, ARMS.index(arm), seed)
        done = 0
        while done < moves:
            T0, q0 = random_grasp(arm, T_reg, rng, (-0.05, 0.05, -0.04, 0.05), (0.01, 0.03))
            u = rng.normal(size=3)
            u[2] *= 0.2
            u /= np.linalg.norm(u)
            d_max = max(travel_cm) / 100.0
            n = int(np.ceil(d_max / 0.005))
            qs, ok, q = [q0], True, q0
            for k in range(1, n + 1):
                res = ik(invert(T_reg) @ make(T0[:3, :3], T0[:3, 3] + u * d_max * k / n), arm, limits, q)
                if not res.ok:
                    ok = False
                    break
                assert res.q is not None
                q = res.q
                qs.append(q)
            if not ok:
                continue
            # Arrive at the start from a random direction, so the slack starts in any state.
            m.reset_backlash(q0)
            m.update_motor(q0 + rng.normal(0.0, 0.02, 6) * np.array([1, 1, 0.05, 1, 1, 1]))
            m.update_motor(q0)

            e0 = _tip_error(T_reg, m, arm, q0)
            for k, qq in enumerate(qs[1:], start=1):
                for s in np.linspace(0.0, 1.0, 11)[1:]:
                    m.update_motor(qs[k - 1] + (qq - qs[k - 1]) * s)
                dist_cm = 100.0 * d_max * k / n
                for d in travel_cm:
                    if abs(dist_cm - d) < 1e-9:
                        changes[d].append(float(np.linalg.norm(_tip_error(T_reg, m, arm, qq) - e0)))
            done += 1
    return {d: float(np.mean(v)) for d, v in changes.items()}
