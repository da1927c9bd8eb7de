from pathlib import Path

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


RIG_FILE = Path(__file__).parent / "data" / "calibrated_rig.json"


def make_calibrated_rig():
    """The default rig with a small learned error model (30 poses per arm, one frame each):
    enough for execution tests. About a minute, so it is kept in ``tests/data``: after a change
    to the sim's rig or to calibration, ``python tests/conftest.py`` makes the file again."""
    from dataclasses import replace

    from autonomy.harness.rig_calibration import calibrate_error_models, calibrate_sim_rig, level_dense_stereo

    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=0)
    calib = calibrate_sim_rig(world)
    calibrate_error_models(world, calib, poses=30, frames=1)
    level_dense_stereo(world, calib)
    return calib


@pytest.fixture(scope="session")
def calibrated_rig():
    """:func:`make_calibrated_rig`'s calibration, read from its file (the same numbers: the
    calibration is seeded; its making is tested in ``test_calibration`` and ``test_estimation``)."""
    from autonomy.perception.calibration import StereoCalibration

    sim = SimConfig()
    return StereoCalibration.load(RIG_FILE, f"sim-stereo-{sim.rig.seed}", (sim.camera.width, sim.camera.height))


@pytest.fixture(scope="session")
def calibration_file(calibrated_rig, tmp_path_factory):
    """The calibrated rig saved to a file, for servers started in a subprocess."""
    p = tmp_path_factory.mktemp("calib") / "calibration.json"
    calibrated_rig.save(p)
    return p


@pytest.fixture(scope="session")
def postgres():
    """A real PostgreSQL server for this test session (its database emptied by ``store``);
    skipped, with the reason, where it cannot start, but required where DEBRIDE_REQUIRE_POSTGRES
    is set (``.ci/run``)."""
    import os

    from pg import PostgresServer

    try:
        server = PostgresServer().start()
    except (RuntimeError, OSError) as e:
        if os.environ.get("DEBRIDE_REQUIRE_POSTGRES"):
            raise
        pytest.skip(f"no PostgreSQL server: {e}")
    yield server
    server.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def store(request, tmp_path, monkeypatch):
    """A store's ``--db``, empty: a SQLite file, and a PostgreSQL server's database (its
    recordings in this test's folder)."""
    if request.param == "sqlite":
        return str(tmp_path / "store.sqlite")
    server = request.getfixturevalue("postgres")
    server.reset()
    monkeypatch.setenv("DEBRIDE_RECORDINGS", str(tmp_path))
    return server.url


if __name__ == "__main__":
    make_calibrated_rig().save(RIG_FILE)
    RIG_FILE.chmod(0o644)
    print(f"wrote {RIG_FILE}")


def page_box(page, selector: str) -> dict:
    """An element's box in a browser page (the console's map is redrawn live: asked again until
    the element is there)."""
    import time

    for _ in range(50):
        box = page.locator(selector).first.bounding_box()
        if box is not None:
            return box
        time.sleep(0.05)
    raise AssertionError(f"{selector} is not on the page")
