import cv2
import numpy as np
import pytest

from autonomy.geometry import make, rot_x
from autonomy.kinematics import grasp_pose
from autonomy.sim.oracle import drive_true
from autonomy.sim.render import MARK_COLOURS, BoardView, RenderView, mark_points
from autonomy.sim.world import SimWorld


@pytest.fixture(scope="module")
def world():
    return SimWorld(seed=5)


def test_checkerboard_corners_land_where_opencv_projects_them(world):
    """Render a board alone, find its corners with OpenCV, compare with cv2.projectPoints."""
    squares, s = (9, 7), 0.006
    T_board = make(rot_x(0.25), (-0.03, -0.03, 0.02))
    view = RenderView((), None, (), BoardView(T_board, squares, s))
    images = world.renderer.render(view, np.random.default_rng(0))
    inner = np.array([[i * s, j * s, 0.0] for j in range(1, squares[1]) for i in range(1, squares[0])])
    pts_world = inner @ T_board[:3, :3].T + T_board[:3, 3]
    for img, cam in zip(images, (world.rig.left, world.rig.right)):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        found, corners = cv2.findChessboardCorners(gray, (squares[0] - 1, squares[1] - 1))
        assert found
        corners = cv2.cornerSubPix(
            gray, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
        ).reshape(-1, 2)
        T = cam.T_camera_world
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        ref, _ = cv2.projectPoints(pts_world, rvec, T[:3, 3], cam.K, cam.dist)
        ref = ref.reshape(-1, 2)
        d = np.linalg.norm(corners[:, None, :] - ref[None, :, :], axis=2).min(axis=1)
        assert d.max() < 0.5, d.max()


def _blob_centroid(img, colour, near, radius=40):
    x0, y0 = int(near[0]), int(near[1])
    patch = img[y0 - radius : y0 + radius, x0 - radius : x0 + radius].astype(float)
    dist = np.linalg.norm(patch - np.array(colour, float), axis=2)
    w = np.clip(1.0 - dist / 60.0, 0.0, 1.0)
    ys, xs = np.mgrid[y0 - radius : y0 + radius, x0 - radius : x0 + radius]
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()]), w.sum()


def test_mark_centres_land_where_opencv_projects_them():
    world = SimWorld(seed=6)
    world.config.camera  # noqa: B018
    drive_true(world, "left", grasp_pose(-0.02, 0.03, 0.3, tip_z=0.02))
    view = world.render_view()
    view = RenderView((), None, tuple(a for a in view.arms if a.arm == "left"))
    images = world.renderer.render(view, np.random.default_rng(1))
    arm = view.arms[0]
    checked = 0
    for img, cam in zip(images, (world.rig.left, world.rig.right)):
        T = cam.T_camera_world
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        for finger, k, centre, _ in mark_points(arm):
            ref, _ = cv2.projectPoints(centre[None], rvec, T[:3, 3], cam.K, cam.dist)
            ref = ref.reshape(-1, 2)[0]
            # Mask out the other mark of the same finger (same colour) by a tight window.
            c, mass = _blob_centroid(img, MARK_COLOURS[("left", finger)], ref, radius=6)
            assert mass > 5
            assert np.linalg.norm(c - ref) < 0.5, (finger, k, c, ref)
            checked += 1
    assert checked == 8


def test_same_seed_same_images_different_seed_different():
    a = SimWorld(seed=7).render()
    b = SimWorld(seed=7).render()
    c = SimWorld(seed=8).render()
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_marks_hidden_when_turned_away_from_the_cameras():
    world = SimWorld(seed=6)
    T = grasp_pose(-0.02, 0.03, 0.3, tip_z=0.02, tilt=-0.6)  # marks face down
    drive_true(world, "left", T)
    left, right = world.render()
    for img in (left, right):
        for finger in (0, 1):
            colour = np.array(MARK_COLOURS[("left", finger)], float)
            close = np.linalg.norm(img.astype(float) - colour, axis=2) < 25
            assert close.sum() == 0


def test_carried_fragment_hides_the_marks_behind_it():
    """A fragment held between the jaws blocks the ray to the marks on the far side of it."""
    from autonomy.sim.render import FragmentView, _Occluder, mark_visible

    world = SimWorld(seed=6)
    arm = world.render_view().arms[0]
    cam = world.rig.left
    finger, _, centre, normal = mark_points(arm)[0]
    occ = _Occluder()
    assert mark_visible(cam, centre, normal, occ, "left.jaw1") or normal @ (cam.centre - centre) <= 0
    # A slab of foam between the mark and the camera.
    mid = centre + 0.05 * (cam.centre - centre) / np.linalg.norm(cam.centre - centre)
    outline = np.array([[-0.01, -0.01], [0.01, -0.01], [0.01, 0.01], [-0.01, 0.01]])
    occ.prisms.append(FragmentView(outline, 0.004, make(np.eye(3), mid - [0, 0, 0.002])))
    assert not mark_visible(cam, centre, normal, occ, "left.jaw1")


def test_a_renderer_that_drew_a_fragment_in_one_place_draws_it_moved_as_a_new_renderer_would():
    """The still parts' faces and the last view's picture are kept between frames: after a
    fragment moves (or leaves the view) the picture is exactly that of a renderer that never saw
    it elsewhere; a view seen again gets fresh noise; and the noise
    is the signed noise added with saturation (uint8, clipped at 0 and 255)."""
    from dataclasses import replace

    from autonomy.sim.render import Renderer

    world = SimWorld(seed=9)
    view = world.render_view()
    frag = view.fragments[0]
    T = frag.T_world_fragment.copy()
    T[:3, 3] += (0.012, -0.004, 0.0)
    moved = replace(view, fragments=(replace(frag, T_world_fragment=T), *view.fragments[1:]))
    gone = replace(view, fragments=view.fragments[1:])

    def fresh(v):
        return Renderer(world.rig, world.config.camera, world.config.rig.seed, world.scene.surface).render(
            v, np.random.default_rng(3)
        )

    kept = Renderer(world.rig, world.config.camera, world.config.rig.seed, world.scene.surface)
    kept.render(view, np.random.default_rng(3))
    for v in (moved, gone, view, view):  # the same view twice: drawn again only as its noise
        assert all(np.array_equal(a, b) for a, b in zip(kept.render(v, np.random.default_rng(3)), fresh(v)))
    assert not np.array_equal(kept.render(view, np.random.default_rng(4))[0], fresh(view)[0])
    assert not np.array_equal(fresh(moved)[0], fresh(view)[0])

    quiet = replace(world.config.camera, noise_sigma=0.0)
    clean = Renderer(world.rig, quiet, world.config.rig.seed, world.scene.surface).render(
        view, np.random.default_rng(3)
    )
    noisy = fresh(view)
    noise = kept._noise[0]
    dy, dx = np.random.default_rng(3).integers(0, 64, 2)
    signed = noise[0].astype(int) - noise[1].astype(int)
    field = np.empty_like(noise[0], dtype=np.int8)  # the left camera's field, drawn again as the renderer draws it
    cv2.setRNGSeed(int(np.random.default_rng([world.config.rig.seed, 5]).integers(2**31 - 1)))
    cv2.randn(field, 0.0, world.config.camera.noise_sigma)
    assert np.array_equal(signed, field.astype(int))
    want = np.clip(clean[0].astype(int) + signed[dy : dy + clean[0].shape[0], dx : dx + clean[0].shape[1]], 0, 255)
    assert np.array_equal(noisy[0], want) and np.abs(signed).max() > 0
