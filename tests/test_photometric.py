"""Photometric servoing: the luminance interaction matrix against finite differences of an analytic
rendering (a smooth texture evaluated where each pixel's ray meets the plane; numpy and scipy, apart
from the OpenCV warping), and ViSP's photometric reference case run to convergence."""

import numpy as np
from expm_reference import hat, pose
from scipy.linalg import expm

from ibvs_gym.controllers.photometric import photometric_twist
from ibvs_gym.features.photometric import (
    PlaneRenderer,
    image_gradients,
    luminance,
    luminance_interaction_matrix,
)

K = np.array([[870.0, 0, 160.0], [0, 870.0, 120.0], [0, 0, 1]])
W, H = 320, 240


def analytic_image(T_c_o, du=0.0, dv=0.0):
    """I(u + du, v + dv) of the texture f(X, Y) = 128 + 60 sin(40 X + 1) cos(30 Y) + 20 sin(70 (X + Y))
    on the plane z_o = 0, with the depth of each pixel's point."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u + du - K[0, 2]) / K[0, 0], (v + dv - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    n, t = T_c_o[:3, 2], T_c_o[:3, 3]
    depth = (n @ t) / (rays @ n)  # Z along the optical axis: X = Z (x, y, 1) on n . (X - t) = 0
    P = rays * depth[..., None]
    Po = (P - t) @ T_c_o[:3, :3]  # R^T (X - t)
    X, Y = Po[..., 0], Po[..., 1]
    return 128 + 60 * np.sin(40 * X + 1) * np.cos(30 * Y) + 20 * np.sin(70 * (X + Y)), depth


def test_luminance_interaction_matrix_is_the_finite_difference_of_the_rendering():
    rng = np.random.default_rng(3)
    for _ in range(3):
        # t drawn before the rotation (keyword arguments are evaluated in order)
        T = pose(
            t=[rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.9, 1.3)],
            rotvec_deg=rng.uniform(-15, 15, 3),
        )
        _, Z = analytic_image(T)
        g = 1e-4  # px: the image gradient of the analytic image
        Iu = (analytic_image(T, du=g)[0] - analytic_image(T, du=-g)[0]) / (2 * g)
        Iv = (analytic_image(T, dv=g)[0] - analytic_image(T, dv=-g)[0]) / (2 * g)
        L = luminance_interaction_matrix(Iu, Iv, K, Z, border=10)
        h = 1e-6
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = h
            plus = luminance(analytic_image(np.linalg.inv(expm(hat(xi))) @ T)[0])
            minus = luminance(analytic_image(np.linalg.inv(expm(hat(-xi))) @ T)[0])
            fd = (plus - minus) / (2 * h)
            assert np.abs(L[:, k] - fd).max() < 1e-5 * np.abs(L[:, k]).max(), k


def run_visp_case(renderer, iterations=400):
    """ViSP's photometricVisualServoing: L* at the desired image with Z = 1 m, lambda 30, mu 0.01 then
    1e-4 after 90 iterations, dt 0.04 s; stop at SSD < 1e4. Returns (iterations, final pose, SSDs)."""
    T_star = pose(t=[0, 0, 1.0])
    I_star = renderer.render(T_star)
    L_star = luminance_interaction_matrix(*image_gradients(I_star), K, 1.0)
    T = pose([15, -5, 20], [0, 0, 1.2])
    ssd = []
    for it in range(1, iterations + 1):
        e = luminance(renderer.render(T)) - luminance(I_star)
        ssd.append(float(e @ e))
        if ssd[-1] < 1e4:
            break
        v = photometric_twist(e, L_star, 30.0, 0.01 if it <= 90 else 1e-4)
        T = np.linalg.inv(expm(hat(v) * 0.04)) @ T
    return it, T, ssd


def test_the_visp_reference_case_converges():
    """From (0, 0, 1.2 m, theta u (15, -5, 20) deg) to the plane at 1 m: SSD < 1e4 within 400 iterations
    (measured: 125), the camera within 1 mm and 0.3 deg of the desired pose (measured: 0.03 mm and
    0.18 deg at the stop: the residual is the weakly observable orbit about the scene's centre)."""
    renderer = PlaneRenderer(K, W, H)
    it, T, ssd = run_visp_case(renderer)
    assert ssd[-1] < 1e4 and it < 400, (it, ssd[-1])
    assert np.abs(T[:3, 3] - [0, 0, 1.0]).max() < 1e-3
    angle = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 0.3, angle
