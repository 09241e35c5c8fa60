"""The keypoint front end on images MuJoCo renders, against the true projection of the textured plane.

The truth is computed here from the poses alone: a pixel of the desired image and its point on the plane
z_o = 0 map to the current image through H = K [r1 r2 t]_c [r1 r2 t]_d^-1 K^-1 (the plane's homography
between the two cameras, from each camera's pose of the target), written apart from the front end."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer
from ibvs_gym.features.keypoints import KeypointFrontEnd

W, H = 320, 240
K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])


def pose(degrees, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(degrees)).as_matrix()
    T[:3, 3] = t
    return T


DESIRED = pose([0, 0, 0], [0.0, 0.0, 0.5])
CURRENT = {
    "tilted": pose([8, -5, 15], [0.03, -0.02, 0.6]),
    "closer, turned": pose([-4, 6, -25], [-0.02, 0.03, 0.42]),
}


def true_homography(T_c, T_d):
    """Desired pixels -> current pixels of the plane z_o = 0."""
    M = lambda T: np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])  # noqa: E731
    return K @ M(T_c) @ np.linalg.inv(M(T_d)) @ np.linalg.inv(K)


def apply(Hm, px):
    p = np.c_[px, np.ones(len(px))] @ Hm.T
    return p[:, :2] / p[:, 2:]


@pytest.fixture(scope="module")
def images():
    r = MujocoPlaneRenderer(K, W, H)
    try:
        yield r.render(DESIRED), {name: r.render(T) for name, T in CURRENT.items()}
    finally:
        r.close()


#: What each detector's correspondences must reach on these images: the fewest inliers, the inliers'
#: median and 95th-percentile true error, px, and the fitted homography's largest error over the whole
#: overlap, px, extrapolated far from the matches (ORB's keypoints sit on its pyramid's coarser levels too:
#: about half a pixel less precise than SIFT's). Measured: ORB 0.76-0.88 / 1.68-1.73 / 1.8-4.2, SIFT
#: 0.15-0.22 / 0.62-0.65 / 0.5-1.5. At the matches themselves the homography is within 1 px (95 %) for both.
BOUNDS = {"orb": (100, 1.0, 2.0, 5.0), "sift": (40, 0.4, 1.0, 2.0)}


@pytest.mark.parametrize("detector", ["orb", "sift"])
@pytest.mark.parametrize("view", list(CURRENT))
def test_the_correspondences_are_the_true_projection_and_ransac_finds_the_plane(images, detector, view):
    desired, current = images
    fe = KeypointFrontEnd(K, detector=detector, ransac_px=2.0)
    assert fe.set_desired(desired) > 100
    c = fe.match(current[view])
    Ht = true_homography(CURRENT[view], DESIRED)
    err = np.linalg.norm(apply(Ht, c.desired) - c.current, axis=1)  # each match's distance to the truth, px
    fewest, median, p95, model_px = BOUNDS[detector]
    assert c.inlier.sum() >= fewest
    assert np.median(err[c.inlier]) < median and np.percentile(err[c.inlier], 95) < p95
    # inlier precision and recall against the truth
    assert np.mean(err[c.inlier] < 3.0) >= 0.98
    assert np.mean(c.inlier[err < 1.0]) >= 0.95
    # RANSAC's homography against the true one, on the desired pixels whose image is in the current one
    grid = np.array([[u, v] for u in np.arange(10, W, 20.0) for v in np.arange(10, H, 20.0)])
    mapped = apply(Ht, grid)
    seen = (mapped[:, 0] >= 0) & (mapped[:, 0] < W) & (mapped[:, 1] >= 0) & (mapped[:, 1] < H)
    assert seen.sum() > 50
    assert np.abs(apply(c.model, grid[seen]) - mapped[seen]).max() < model_px
    at_matches = np.linalg.norm(apply(c.model, c.desired[c.inlier]) - apply(Ht, c.desired[c.inlier]), axis=1)
    assert np.percentile(at_matches, 95) < 1.0


def test_wrong_correspondences_are_matched_and_ransac_flags_them(images):
    """A repeated pattern: the current image's left half pasted over its right half makes every match
    there wrong (it lies half an image away from its true place); RANSAC must flag them."""
    desired, current = images
    img = current["tilted"].copy()
    img[:, W // 2 :] = img[:, : W - W // 2]
    fe = KeypointFrontEnd(K, detector="orb")
    fe.set_desired(desired)
    c = fe.match(img)
    err = np.linalg.norm(apply(true_homography(CURRENT["tilted"], DESIRED), c.desired) - c.current, axis=1)
    assert np.mean(err > 10.0) > 0.1  # the front end did match the clutter
    # (the ratio test drops most of the repeated keypoints, whose two nearest are alike: 29 matches are left)
    assert np.mean(err[c.inlier] < 3.0) >= 0.98 and c.inlier.sum() >= 15
    assert not c.inlier[err > 10.0].any()


def test_equal_images_give_equal_correspondences(images):
    desired, current = images
    fe = KeypointFrontEnd(K, seed=3)
    fe.set_desired(desired)
    a, b = fe.match(current["tilted"]), fe.match(current["tilted"])
    for name in ("current", "desired", "ratio", "inlier", "model"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_padded_puts_inliers_first_in_normalized_coordinates(images):
    desired, current = images
    fe = KeypointFrontEnd(K)
    fe.set_desired(desired)
    c = fe.match(current["tilted"])
    out = fe.padded(c, 64)
    assert out["count"] == 64 and out["valid"].sum() == 64 and out["inlier"].all()  # plenty of inliers
    # each row is one correspondence of c, in normalized coordinates computed here
    norm = lambda px: np.c_[(px[:, 0] - K[0, 2]) / K[0, 0], (px[:, 1] - K[1, 2]) / K[1, 1]]  # noqa: E731
    rows = np.c_[norm(c.current), norm(c.desired)]
    got = np.c_[out["current"], out["desired"]]
    assert np.abs(got[:, None, :] - rows[None]).max(axis=2).min(axis=1).max() < 1e-6  # float32 of these
    scores = out["score"]
    assert (np.diff(scores) <= 1e-7).all() and ((scores > 0) & (scores <= 1)).all()  # the surest first
    big = fe.padded(c, len(c) + 10)
    n = len(c)
    assert big["count"] == n and big["valid"][:n].all() and not big["valid"][n:].any()
    assert not big["current"][n:].any() and big["inlier"][: c.inlier.sum()].all() and not big["inlier"][n:].any()


def test_bad_arguments_are_refused_naming_them(images):
    desired, _ = images
    with pytest.raises(ValueError, match="detector"):
        KeypointFrontEnd(K, detector="surf")
    with pytest.raises(ValueError, match="model"):
        KeypointFrontEnd(K, model="affine")
    with pytest.raises(ValueError, match="ratio"):
        KeypointFrontEnd(K, ratio=1.5)
    with pytest.raises(ValueError, match="K must be"):
        KeypointFrontEnd(np.eye(2))
    fe = KeypointFrontEnd(K)
    with pytest.raises(RuntimeError, match="set_desired"):
        fe.match(desired)
    with pytest.raises(ValueError, match="gray image"):
        fe.set_desired(np.zeros((4, 4, 3)))
    # a blank image has no keypoints: no correspondences, no model, nothing raised
    fe.set_desired(desired)
    c = fe.match(np.zeros((H, W)))
    assert len(c) == 0 and c.model is None and fe.padded(c, 8)["count"] == 0
