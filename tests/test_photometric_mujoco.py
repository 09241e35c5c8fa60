"""MuJoCo's textured plane and binary region: the rendered images against an analytic rendering (numpy, a
smooth texture evaluated where each pixel's ray meets the plane), the image moments against the exact
moments of the polygon, and ViSP's photometric and moment-polygon cases servoed on MuJoCo's images."""

import numpy as np
import pytest
from expm_reference import pose
from scipy.ndimage import binary_erosion
from test_photometric import analytic_image, run_visp_case

from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer, region_renderer
from ibvs_gym.features.moments import image_moments, moment_features, polygon_moments
from ibvs_gym.features.photometric import (
    VISP_PLANE_SIZE,
    PlaneRenderer,
)

K = np.array([[870.0, 0, 160.0], [0, 870.0, 120.0], [0, 0, 1]])
W, H = 320, 240
POSES = (((0.0, 0.0, 1.0), (0, 0, 0)), ((0.02, -0.01, 1.2), (15, -5, 20)), ((0.03, 0.02, 0.9), (-10, 8, -40)))


def smooth_texture(shape=(344, 480)):
    """The analytic texture of test_photometric sampled at the texel centres of ViSP's rectangle."""
    h, w = shape
    sx, sy = VISP_PLANE_SIZE
    X = -sx / 2 + sx * (np.arange(w) + 0.5) / w
    Y = -sy / 2 + sy * (np.arange(h) + 0.5) / h
    X, Y = np.meshgrid(X, Y)
    return 128 + 60 * np.sin(40 * X + 1) * np.cos(30 * Y) + 20 * np.sin(70 * (X + Y))


@pytest.fixture(scope="module")
def smooth_renderer():
    r = MujocoPlaneRenderer(K, W, H, smooth_texture())
    yield r
    r.close()


@pytest.mark.parametrize(("t", "thetau"), POSES)
def test_mujoco_images_equal_the_analytic_rendering(smooth_renderer, t, thetau):
    """Inside the plane's image (10 px from its edge), MuJoCo's pixels are the texture where each pixel's
    ray meets the plane: 0.33 gray levels off on average, at most 1.5 (the texels are rounded to
    integers); the analytic image moved by half a pixel (the index/continuous convention confused) is
    0.9-1.5 off, so the check sees it."""
    T = pose(thetau, t)
    inside = binary_erosion(PlaneRenderer(K, W, H, np.ones((8, 8)), VISP_PLANE_SIZE).render(T) > 0.999, iterations=10)
    assert inside.sum() > 0.3 * W * H
    got = smooth_renderer.render(T)

    def error(shift):
        return np.abs(got - analytic_image(T, du=shift, dv=shift)[0])[inside]

    assert error(0.0).mean() < 0.5 and error(0.0).max() < 2.0
    assert error(0.5).mean() > 2 * error(0.0).mean() and error(-0.5).mean() > 2 * error(0.0).mean()


def test_mujoco_and_opencv_renderings_of_the_camera_texture_agree():
    mj, cv = MujocoPlaneRenderer(K, W, H), PlaneRenderer(K, W, H)
    try:
        for t, thetau in POSES:
            a, b = mj.render(pose(thetau, t)), cv.render(pose(thetau, t))
            assert np.abs(a - b).mean() < 3.0
            assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.99
    finally:
        mj.close()
    with pytest.raises(RuntimeError, match="closed"):
        mj.render(np.eye(4))


def test_the_visp_photometric_case_converges_on_mujoco_images():
    """ViSP's photometric example (test_photometric's run_visp_case) with MuJoCo's images: SSD < 1e4 within 400
    iterations, the pose within 0.5 mm and 0.5 deg (measured: 113 iterations, ViSP's count, i.e. 112
    updates; 0.06 mm, 0.18 deg)."""
    r = MujocoPlaneRenderer(K, W, H)
    try:
        it, T, ssd = run_visp_case(r)
        assert ssd[-1] < 1e4 and it < 400, (it, ssd[-1])
        angle = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
        assert np.abs(T[:3, 3] - [0, 0, 1.0]).max() < 5e-4 and angle < 0.5
    finally:
        r.close()


def test_image_moments_of_a_pixel_block_in_closed_form():
    """A block of whole pixels: m00, m10, m01, m11 are exactly the integrals over the pixels' squares
    (the moments of the rectangle polygon around them), m20 and m02 exceed the sums at the centres by
    the squares' own spread, count / 12 / f^2 per unit of area."""
    Km = np.array([[500.0, 0, 31.0], [0, 400.0, 17.0], [0, 0, 1]])
    mask = np.zeros((40, 60), dtype=bool)
    mask[5:25, 10:45] = True
    M = image_moments(mask, Km, 2)
    x0, x1 = (10 - 0.5 - 31) / 500, (44 + 0.5 - 31) / 500
    y0, y1 = (5 - 0.5 - 17) / 400, (24 + 0.5 - 17) / 400
    P = polygon_moments(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), 2)
    for p, q in ((0, 0), (1, 0), (0, 1), (1, 1)):
        assert M[p, q] == pytest.approx(P[p, q], rel=1e-12, abs=1e-15)
    count = mask.sum() / (500 * 400)
    assert P[2, 0] - M[2, 0] == pytest.approx(count / 12 / 500**2, rel=1e-9)
    assert P[0, 2] - M[0, 2] == pytest.approx(count / 12 / 400**2, rel=1e-9)
    assert M[2, 1] == 0 and M[1, 2] == 0  # above the order: zero, as polygon_moments's
    with pytest.raises(ValueError, match=r"^mask: the region is empty"):
        image_moments(np.zeros((4, 4), dtype=bool), Km, 2)
    with pytest.raises(ValueError, match=r"^order"):
        image_moments(mask, Km, 11)


def rectangle_view(T):
    rect = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [0.2, 0.1, 0.0], [-0.2, 0.1, 0.0]])
    P = rect @ T[:3, :3].T + T[:3, 3]
    return P[:, :2] / P[:, 2:]


def test_moments_of_mujocos_binary_image_approach_the_polygons():
    """ViSP's moment-polygon rectangle rendered 640 x 480 (f 600 px): the area within 0.3 %, and the six
    features (x_n, y_n, a_n, s_x, s_y, alpha) within 2e-3 of the exact ones, from the start and the goal."""
    Km = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
    r = region_renderer(Km, 640, 480, (0.4, 0.2))
    try:
        goal = pose(t=[0, 0, 1.0])
        a_star = polygon_moments(rectangle_view(goal), 0)[0, 0]
        for T in (goal, pose([-20, -20, -30], [-0.1, -0.1, 1.5])):
            img = r.render(T)
            assert set(np.unique(img)) <= {0.0, 255.0}
            Mi, Mp = image_moments(img > 127, Km, 3), polygon_moments(rectangle_view(T), 3)
            assert Mi[0, 0] == pytest.approx(Mp[0, 0], rel=3e-3)
            fi, fp = moment_features(Mi, a_star, 1.0), moment_features(Mp, a_star, 1.0)
            np.testing.assert_allclose(fi, fp, atol=2e-3)
    finally:
        r.close()
