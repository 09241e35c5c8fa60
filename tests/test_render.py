"""Rendering: what each mark shows (checked at the pixels an independent projection gives), the vector
env's frames against the single env's, the grid, and human mode through gymnasium's wrappers."""

import gymnasium as gym
import numpy as np
import pytest

from ibvs_gym.envs import PointServoEnv, PointServoVectorEnv
from ibvs_gym.envs.render import BACKGROUND, CURRENT, DESIRED, TRAIL, Trails, frame, grid

SCALE = 0.5


def project(env):
    """True pixels from the privileged pose alone: numpy pinhole, apart from the env's kernels."""
    st = env.unwrapped.true_state()
    P = st.points_c[0]
    cam = env.unwrapped.config.camera
    return np.c_[cam.fx * P[:, 0] / P[:, 2] + cam.cx, cam.fy * P[:, 1] / P[:, 2] + cam.cy]


def near(img, uv, color, tol=40):
    """Whether the pixel at uv (frame coordinates) has ``color`` within ``tol`` per channel."""
    u, v = np.rint(uv).astype(int)
    return bool(np.abs(img[v, u].astype(int) - color).max() <= tol)


def test_frame_marks_desired_current_links_and_trails_where_the_projection_puts_them():
    env = gym.make("ibvs_gym/PointServo-v0", render_mode="rgb_array", tier="large_rotation")
    env.reset(seed=4)
    past = []
    for _ in range(15):  # a sideways drift with a turn: curved trails
        past.append(project(env))
        env.step(np.array([0.15, 0.05, 0.0, 0.0, 0.0, 0.2], np.float32))
    img = env.render()
    uv, uv_star = project(env) * SCALE, env.unwrapped.core.uv_star * SCALE
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    for p in uv:
        assert tuple(img[tuple(np.rint(p[::-1]).astype(int))]) == CURRENT  # a disc's centre is solid
    for q in uv_star:
        assert near(img, q, DESIRED, tol=60)  # a cross's centre, anti-aliased
    # the grey correspondence line halfway between each current and desired point, unless a mark is there
    for p, q in zip(uv, uv_star, strict=True):
        mid = img[tuple(np.rint(((p + q) / 2)[::-1]).astype(int))].astype(int)
        if np.linalg.norm(p - q) > 20:
            assert mid.max() - mid.min() < 40 and mid.max() < 220, mid
    # each past position lies on its point's trail (but those the current disc covers)
    hits = [
        near(img, pj * SCALE, TRAIL, tol=110)
        for pos in past
        for j, pj in enumerate(pos)
        if np.linalg.norm(pj * SCALE - uv[j]) > 5
    ]
    assert len(hits) > 20 and np.mean(hits) > 0.9, hits
    # far from every mark the frame is background
    assert tuple(img[120, 5]) == BACKGROUND or tuple(img[235, 160]) == BACKGROUND


def test_frame_is_sub_pixel_and_skips_points_behind_the_camera():
    uv_star = np.array([[100.0, 100.0], [300.0, 100.0], [300.0, 300.0], [100.0, 300.0]])
    uv = uv_star + 40.0
    a = frame(640, 480, SCALE, uv_star, uv, np.zeros((0, 4, 2)))
    b = frame(640, 480, SCALE, uv_star, uv + 0.25, np.zeros((0, 4, 2)))
    assert not np.array_equal(a, b)  # a quarter of a (scaled) pixel shows: anti-aliased, 1/16 px coordinates
    behind = uv.copy()
    behind[1] = -1e9  # what core.true_pixels gives for Z <= 0
    c = frame(640, 480, SCALE, uv_star, behind, np.stack([uv, behind]))
    assert tuple(c[tuple(np.rint(uv[0, ::-1] * SCALE).astype(int))]) == CURRENT
    u1, v1 = (uv[1] * SCALE).astype(int)
    region = c[v1 - 3 : v1 + 4, u1 - 3 : u1 + 4]
    assert not (region == CURRENT).all(axis=-1).any()  # the point behind is not drawn where it was
    nan = uv.copy()
    nan[2] = np.nan
    frame(640, 480, SCALE, uv_star, nan, np.stack([nan, uv]))  # no error on non-finite input


def test_overlay_says_the_step_error_and_the_ending():
    uv_star = np.array([[100.0, 100.0], [300.0, 100.0], [300.0, 300.0], [100.0, 300.0]])
    args = (640, 480, SCALE, uv_star, uv_star + 300.0, np.zeros((0, 4, 2)))
    plain, counted = frame(*args), frame(*args, step=12, pixel_error=3.5)
    band = slice(0, 20), slice(0, 160)
    assert (plain[band] == BACKGROUND).all(axis=-1).mean() > (counted[band] == BACKGROUND).all(axis=-1).mean()
    line2 = slice(20, 40), slice(0, 160)

    def colored(img, color):
        return (np.abs(img[line2].astype(int) - color).max(axis=-1) < 30).sum()

    assert colored(frame(*args, step=1, status="converged"), DESIRED) > 20 and colored(plain, DESIRED) == 0
    assert colored(frame(*args, step=1, status="out of view"), CURRENT) > 20


def test_env_overlay_reports_success_and_failure():
    from ibvs_gym.policies import IBVSPolicy

    env = gym.make("ibvs_gym/PointServo-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    policy = IBVSPolicy.from_env(env)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
        done = term or trunc
    assert info["is_success"]
    green = (np.abs(env.render()[20:40, :160].astype(int) - DESIRED).max(axis=-1) < 30).sum()
    assert green > 20


def test_trails_keep_the_last_positions_of_each_row_in_order():
    t = Trails(2, 1, length=3)
    for k in range(5):
        t.push(np.full((2, 1, 2), float(k)))
    np.testing.assert_array_equal(t.of(0)[:, 0, 0], [2.0, 3.0, 4.0])
    t.clear(np.array([1]))
    assert t.of(1).shape == (0, 1, 2)
    t.push(np.full((2, 1, 2), 9.0))
    np.testing.assert_array_equal(t.of(1)[:, 0, 0], [9.0])
    np.testing.assert_array_equal(t.of(0)[:, 0, 0], [3.0, 4.0, 9.0])


def test_vector_frames_equal_the_single_envs_frames():
    n, rng = 3, np.random.default_rng(2)
    vec = PointServoVectorEnv(n, render_mode="rgb_array")
    singles = [PointServoEnv(render_mode="rgb_array") for _ in range(n)]
    vec.reset(seed=10)
    for i, e in enumerate(singles):
        e.reset(seed=10 + i)
    for _ in range(8):
        a = rng.uniform(-0.05, 0.05, (n, 6)).astype(np.float32)
        vec.step(a)
        for i, e in enumerate(singles):
            e.step(a[i])
    frames = vec.render()
    assert len(frames) == n
    for f, e in zip(frames, singles, strict=True):
        np.testing.assert_array_equal(f, e.render())
    vec.reset(seed=10, options={"reset_mask": np.array([True, False, False])})
    singles[0].reset(seed=10)
    np.testing.assert_array_equal(vec.render()[0], singles[0].render())  # the trail went with the episode
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert PointServoVectorEnv(2).render() is None
    with pytest.raises(ValueError, match=r"^render_mode "):
        PointServoVectorEnv(2, render_mode="human")
    with pytest.raises(ValueError, match=r"^render_scale"):
        PointServoVectorEnv(2, render_mode="rgb_array", render_scale=0.01)


def test_grid_tiles_frames_in_order():
    frames = [np.full((4, 5, 3), k, np.uint8) for k in range(5)]
    g = grid(frames, columns=2, gap=1)
    assert g.shape == (3 * 4 + 2, 2 * 5 + 1, 3)
    assert (g[0:4, 0:5] == 0).all() and (g[0:4, 6:11] == 1).all() and (g[10:14, 0:5] == 4).all()
    assert (g[10:14, 6:11] == 255).all()  # the empty cell
    assert grid(frames).shape == (2 * 4 + 2, 3 * 5 + 4, 3)  # about square: 3 columns
    with pytest.raises(ValueError, match=r"^frames"):
        grid([])
    with pytest.raises(ValueError, match=r"^frames"):
        grid([frames[0], np.zeros((2, 2, 3), np.uint8)])
    with pytest.raises(ValueError, match=r"^columns"):
        grid(frames, columns=0)


@pytest.fixture
def dummy_display(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    yield pygame
    pygame.display.quit()


def test_human_mode_through_gymnasium(dummy_display):
    """gym.make(render_mode="human") wraps the rgb_array env in gymnasium's HumanRendering (pygame),
    which shows each frame as it steps; the vector HumanRendering shows the vector env's grid."""
    from gymnasium.wrappers import HumanRendering
    from gymnasium.wrappers.vector import HumanRendering as VectorHumanRendering

    with pytest.warns(UserWarning, match="HumanRendering wrapper is being applied"):  # gymnasium says so
        env = gym.make("ibvs_gym/PointServo-v0", render_mode="human")
    assert env.render_mode == "human" and any(isinstance(w, HumanRendering) for w in _wrappers(env))
    env.reset(seed=0)
    env.step(np.zeros(6, np.float32))
    assert dummy_display.display.get_surface().get_size() == (320, 240)
    env.close()
    venv = gym.make_vec(
        "ibvs_gym/PointServo-v0", num_envs=4, vectorization_mode="vector_entry_point", render_mode="rgb_array"
    )
    vec = VectorHumanRendering(venv)
    vec.reset(seed=0)
    vec.step(np.zeros((4, 6), np.float32))
    assert dummy_display.display.get_surface() is not None
    vec.close()
    with pytest.raises(ValueError, match="HumanRendering"):
        PointServoEnv(render_mode="human")


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env
