"""The keypoint envs' appearance (ibvs_gym.envs.appearance): textures, the lighting change, the occluder."""

import numpy as np
import pytest

from ibvs_gym.envs.appearance import (
    HELD_OUT_TEXTURES,
    TEXTURES,
    TRAINING_TEXTURES,
    Lighting,
    paint_disc,
    texture,
    texture_names,
)

pytest.importorskip("cv2")  # the keypoint envs need OpenCV (a test dependency: never skipped in CI)


def test_the_textures_are_scikit_images_in_gray():
    from skimage import color, data

    np.testing.assert_array_equal(texture("camera"), data.camera().astype(np.float64))
    np.testing.assert_allclose(texture("coffee"), color.rgb2gray(data.coffee()) * 255.0, atol=1e-9)
    assert not set(HELD_OUT_TEXTURES) & set(TRAINING_TEXTURES) and set(HELD_OUT_TEXTURES) <= set(TEXTURES)
    for name in TEXTURES:
        t = texture(name)
        assert t.ndim == 2 and 0 <= t.min() and t.max() <= 255
    assert texture_names("moon") == ("moon",) and texture_names(["moon", "coins"]) == ("moon", "coins")
    for bad in ("lena", (), ("camera", 3), 7):
        with pytest.raises(ValueError, match="texture must be one of"):
            texture_names(bad)


def test_the_lighting_is_a_gain_an_offset_and_a_ramp():
    light = Lighting.draw(0.5, np.random.default_rng(0))
    assert 0.75 <= light.gain <= 1.25 and abs(light.offset) <= 20 and 0 <= light.ramp <= 40
    img = np.random.default_rng(1).uniform(0, 255, (120, 160))
    out = light.apply(img, 79.5, 59.5)
    i, j = 17, 130  # one pixel, by the formula written here
    ramp = light.ramp * ((j - 79.5) * np.cos(light.angle) + (i - 59.5) * np.sin(light.angle)) / 160
    assert out[i, j] == pytest.approx(light.gain * img[i, j] + light.offset + ramp)
    assert Lighting().apply(img, 79.5, 59.5) == pytest.approx(img)


def test_the_painted_disc_is_the_pixels_within_its_radius():
    img = np.full((120, 160), 200, dtype=np.uint8)
    paint_disc(img, np.array([40.3, 70.6]), 12.0)
    v, u = np.nonzero(img == 0)
    assert np.all((u - 40.3) ** 2 + (v - 70.6) ** 2 < 144)
    assert len(u) == pytest.approx(np.pi * 144, rel=0.03)
    edge = np.full((120, 160), 200, dtype=np.uint8)
    paint_disc(edge, np.array([-5.0, 60.0]), 10.0)  # half outside the image: its inside part only
    assert 0 < (edge == 0).sum() < np.pi * 100 / 2


def test_a_texture_tuple_draws_one_per_episode_and_renders_it():
    """Each episode's images are those of an env with that texture alone: its desired image, and its current
    image from the same start."""
    from ibvs_gym.envs.keypoint_servo import KeypointServoImagesVectorEnv

    names = ("camera", "coins", "motorcycle")
    env = KeypointServoImagesVectorEnv(6, tier="nominal", texture=names)
    obs, _ = env.reset(seed=3)
    drawn = [ep.texture for ep in env._episode]
    assert len(set(drawn)) > 1
    T = env.core.T_c_o()
    alone = {k: KeypointServoImagesVectorEnv(1, tier="nominal", texture=names[k]) for k in set(drawn)}
    for i, k in enumerate(drawn):
        np.testing.assert_array_equal(obs[i, ..., 1], alone[k].desired_image)
        one, _ = alone[k].reset(seed=0, options={"T_c_o": T[i]})
        np.testing.assert_array_equal(obs[i, ..., 0], one[0, ..., 0])
    for e in (env, *alone.values()):
        e.close()


def test_the_default_episodes_draw_nothing_more():
    """One texture and no lighting: the episodes' starts and images are those of an env given neither argument."""
    from ibvs_gym.envs.keypoint_servo import KeypointServoImagesVectorEnv

    a = KeypointServoImagesVectorEnv(3, tier="nominal", image_noise=3.0)
    b = KeypointServoImagesVectorEnv(3, tier="nominal", image_noise=3.0, texture="camera", lighting=0.0)
    for seed in (0, 1):
        np.testing.assert_array_equal(a.reset(seed=seed)[0], b.reset(seed=seed)[0])
    c = KeypointServoImagesVectorEnv(3, tier="nominal", image_noise=3.0, lighting=0.4)
    obs_c, _ = c.reset(seed=1)
    np.testing.assert_array_equal(c.core.T_c_o(), b.core.T_c_o())  # the lighting draws after the start
    assert not np.array_equal(obs_c[..., 0], b.reset(seed=1)[0][..., 0])
    for e in (a, b, c):
        e.close()


def test_the_lighting_changes_the_current_image_alone():
    from ibvs_gym.envs.keypoint_servo import KeypointServoImagesVectorEnv

    lit = KeypointServoImagesVectorEnv(2, tier="nominal", lighting=0.5)
    plain = KeypointServoImagesVectorEnv(2, tier="nominal")
    obs, _ = lit.reset(seed=4)
    ref, _ = plain.reset(seed=4)
    np.testing.assert_array_equal(obs[..., 1], ref[..., 1])
    for i in range(2):
        light = lit._episode[i].lighting
        want = np.clip(np.rint(light.apply(ref[i, ..., 0].astype(np.float64), 79.5, 59.5)), 0, 255)
        np.testing.assert_array_equal(obs[i, ..., 0], want)
    lit.close()
    plain.close()


def test_the_occluder_paints_the_disc_that_hides_the_points():
    """The painted pixels are the sensor's disc at the step, and a point the sensor hides lies under it."""
    from ibvs_gym.envs.keypoint_servo import KeypointServoImagesVectorEnv, occluder_discs

    env = KeypointServoImagesVectorEnv(8, tier="nominal", occluder=0.15)
    plain = KeypointServoImagesVectorEnv(8, tier="nominal", occluder=0.15)
    env.reset(seed=2)
    plain.views.image = lambda T, ep, disc=None: plain.views.renderer.render_gray(T)  # the same views, no disc
    plain.reset(seed=2)
    zero = np.zeros((8, 6), np.float32)
    seen = 0
    for _ in range(60):
        obs, *_ = env.step(zero)
        ref, *_ = plain.step(zero)
        discs = occluder_discs(env.core)
        po = env.point_observation
        uv = env.core.true_state().uv
        for i in range(8):
            painted = obs[i, ..., 0] != ref[i, ..., 0]
            h, w = painted.shape
            v, u = np.mgrid[0:h, 0:w]
            inside = (u - discs[i, 0]) ** 2 + (v - discs[i, 1]) ** 2 < discs[i, 2] ** 2
            assert not (painted & ~inside).any()
            assert (obs[i, ..., 0][inside] == 0).all()
            hidden = po[i, 24:28] == 0  # PointServo's visibility flags
            if hidden.any():
                seen += 1
                d = np.hypot(*(uv[i, hidden] - discs[i, :2]).T)
                assert (d < discs[i, 2]).all()
    assert seen > 0  # the disc crossed some points in these episodes
    env.close()
    plain.close()


def test_the_appearance_tiers_run_at_the_nominal_tiers_gains():
    """The keypoint envs' appearance tiers take the gains tuned on nominal (zero-shot, as the learners), every
    other entry its own; the tuning script leaves them out."""
    from ibvs_gym.benchmark.features import APPEARANCE_TIERS, FEATURE_ENVS, suite_entries, tier_label, tuned_on

    for env_id in ("ibvs_gym/KeypointServo-v0", "ibvs_gym/KeypointServoImages-v0"):
        entries = suite_entries(env_id)
        assert all(e in entries for e in APPEARANCE_TIERS)
        for tier, kw in entries:
            want = "nominal" if (tier, kw) in APPEARANCE_TIERS else tier_label(tier, kw)
            assert tuned_on(env_id, tier, kw) == want
    near_noise = ("near", {"image_noise": 5.0})
    assert near_noise in FEATURE_ENVS["ibvs_gym/PhotometricServo-v0"]
    assert tuned_on("ibvs_gym/PhotometricServo-v0", *near_noise) == "near, image noise 5.0"
