from autonomy.ports import ArmDriver, Clock, StereoCamera
from autonomy.sim.world import SimWorld


def test_the_sim_implements_the_ports():
    w = SimWorld(seed=0)
    assert all(isinstance(a, ArmDriver) for a in w.arms.values())
    assert isinstance(w.camera, StereoCamera)
    assert isinstance(w.clock, Clock)


def test_the_brain_side_packages_do_not_import_the_sim():
    """Dependencies point inward: only the sim package and the wiring modules may use autonomy.sim."""
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1] / "autonomy"
    wiring = {"trial.py", "rig_calibration.py"}
    for path in root.rglob("*.py"):
        rel = path.relative_to(root)
        if "sim" in rel.parts or str(rel) in wiring:
            continue
        text = path.read_text()
        assert "from autonomy.sim" not in text and "import autonomy.sim" not in text, path
        for banned in ("fastapi", "sqlalchemy", "viser", "server"):
            assert f"import {banned}" not in text and f"from {banned}" not in text, (path, banned)
