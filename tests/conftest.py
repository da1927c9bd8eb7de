import numpy as np
import pytest

from autonomy.config import SimConfig
from autonomy.scene import Fragment, Scene
from autonomy.sim.scene_gen import generate_scene
from autonomy.sim.world import SimWorld


def rect(w: float, h: float) -> np.ndarray:
    """A counter-clockwise rectangle outline w x h [m] centred on the origin."""
    return np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])


def scene_with(fragments: list[Fragment], config: SimConfig | None = None) -> Scene:
    base = generate_scene((config or SimConfig()).scene, 0)
    return Scene(0, tuple(fragments), base.receptacle, base.fragment_area, base.worksurface)


@pytest.fixture
def make_world():
    def build(fragments: list[Fragment], config: SimConfig | None = None, seed: int = 1) -> SimWorld:
        config = config or SimConfig()
        return SimWorld(config, seed=seed, scene=scene_with(fragments, config))

    return build


@pytest.fixture(scope="session")
def calibration():
    """The default rig, calibrated once for the whole test session (about a second)."""
    from dataclasses import replace

    from autonomy.harness.rig_calibration import calibrate_sim_rig

    base = SimConfig()
    return calibrate_sim_rig(SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=0))


@pytest.fixture(scope="session")
def calibrated_rig():
    """The default rig with a small learned error model (30 poses per arm, one frame each):
    enough for execution tests, made once per session."""
    from dataclasses import replace

    from autonomy.harness.rig_calibration import calibrate_error_models, calibrate_sim_rig

    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=0)
    calib = calibrate_sim_rig(world)
    calibrate_error_models(world, calib, poses=30, frames=1)
    return calib


@pytest.fixture(scope="session")
def calibration_file(calibrated_rig, tmp_path_factory):
    """The calibrated rig saved to a file, for servers started in a subprocess."""
    p = tmp_path_factory.mktemp("calib") / "calibration.json"
    calibrated_rig.save(p)
    return p
