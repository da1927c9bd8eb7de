import pathlib

from autonomy.ports import ArmDriver, ArmGroup, Clock, StereoCamera
from autonomy.sim.world import SimWorld

ROOT = pathlib.Path(__file__).resolve().parents[1] / "autonomy"
TRUTH_PACKAGES = ("autonomy.sim", "autonomy.harness")  # what can produce or read the sim's truth


def test_the_sim_implements_the_ports():
    w = SimWorld(seed=0)
    assert all(isinstance(a, ArmDriver) for a in w.arms.values())
    assert isinstance(w.arm_group(), ArmGroup)
    assert isinstance(w.camera, StereoCamera)
    assert isinstance(w.clock, Clock)


def _imports(path: pathlib.Path) -> set[str]:
    import ast

    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_the_brain_imports_nothing_that_can_produce_truth():
    """Dependencies point inward: only the sim and the harness may use the sim (or the harness)."""
    brain = [p for p in ROOT.rglob("*.py") if not {"sim", "harness"} & set(p.relative_to(ROOT).parts)]
    assert len(brain) > 20
    for path in brain:
        for name in _imports(path):
            assert not name.startswith(TRUTH_PACKAGES), (path, name)
            assert name.split(".")[0] not in ("fastapi", "sqlalchemy", "viser", "server"), (path, name)


def test_the_scene_and_mount_generators_live_in_the_sim():
    import autonomy.scene

    assert not hasattr(autonomy.scene, "generate_scene") and not hasattr(autonomy.scene, "true_mounts")


def _reachable(root: object, depth: int = 4) -> list[object]:
    """Every object reachable from ``root`` through public attributes, mappings and sequences."""
    seen: dict[int, object] = {}
    frontier = [root]
    for _ in range(depth):
        nxt = []
        for obj in frontier:
            if id(obj) in seen or isinstance(obj, (str, bytes, int, float, bool, type(None))):
                continue
            seen[id(obj)] = obj
            if isinstance(obj, dict):
                nxt += list(obj.values())
            elif isinstance(obj, (list, tuple, set, frozenset)):
                nxt += list(obj)
            else:
                nxt += [getattr(obj, a) for a in dir(obj) if not a.startswith("_") and not callable(getattr(obj, a))]
        frontier = nxt
    return list(seen.values())


def test_what_the_world_hands_the_brain_leads_to_no_truth():
    """The arm group, camera and clock expose no public path to the world or its truth."""
    from autonomy.sim.adapters import Truth

    w = SimWorld(seed=0)
    for port in (w.arm_group(), w.camera, w.clock):
        for obj in _reachable(port):
            assert not isinstance(obj, (SimWorld, Truth)), (port, obj)
            assert not hasattr(obj, "truth"), (port, obj)
