"""Part 5, ``features``: the other visual features' envs, each baseline tuned there first."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ibvs_gym._io import write_text
from ibvs_gym.baselines import BASELINES, benchmarked
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, episodes_csv, fmt, markdown
from ibvs_gym.evaluation import evaluate_batch, summarize
from ibvs_gym.geometry import se3
from ibvs_gym.sim import desired_features

#: The features part's suite: each env of the other visual features with its tiers (a tier, or (tier, env
#: kwargs)). Its rows are the registry's features-part baselines whose law runs on the env
#: (``baselines.benchmarked(env, "features")``), each tuned here over its law's grid (``Law.grid``, with the
#: options of ``Law.option_grids``). The homography-based law works on PointServo-v0's own points.
FEATURE_TIERS = ("nominal", "large_rotation", "fov_critical", "noisy")


FEATURE_ENVS: dict[str, tuple[str | tuple[str, dict], ...]] = {
    "ibvs_gym/LineServo-v0": FEATURE_TIERS,
    "ibvs_gym/EllipseServo-v0": FEATURE_TIERS,
    "ibvs_gym/MomentServo-v0": FEATURE_TIERS,
    "ibvs_gym/PointServo-v0": FEATURE_TIERS,
    "ibvs_gym/StereoServo-v0": FEATURE_TIERS,
    # a direct method's basin is local: the nominal tier, and the `near` tier (LOCAL_TIERS) with and
    # without image noise, in the OpenCV (warping) and MuJoCo renderings
    "ibvs_gym/PhotometricServo-v0": (
        "nominal",
        "near",
        ("near", {"image_noise": 5.0}),
        ("near", {"renderer": "mujoco"}),
    ),
}


FEATURE_TUNING_EPISODES = 100


def features_part(
    episodes: int, seed: int, out: Path, tuning_episodes: int = FEATURE_TUNING_EPISODES, tiers: list[str] | None = None
) -> str:
    """The other visual features' envs: each baseline tuned over the gain grid (``tuning_episodes``,
    seeds TUNING_SEED + i: max success, then min mean steps, then the smaller gain), then evaluated on
    the evaluation seeds, on each env's tiers (or ``tiers``); returns the markdown report."""
    from ibvs_gym.baselines import LAWS
    from ibvs_gym.evaluation import vector_env
    from ibvs_gym.tuning import GRIDS, TUNING_SEED, preference, tune_gain

    rows, records = [], []
    for env_id, env_tiers in FEATURE_ENVS.items():
        for entry in env_tiers if tiers is None else tiers:
            tier, env_kwargs = (entry, None) if isinstance(entry, str) else entry
            shown = ", ".join([tier, *(f"{k.replace('_', ' ')} {v}" for k, v in (env_kwargs or {}).items())])
            template = vector_env(1, tier, 250, env_kwargs, env_id=env_id)
            for name in benchmarked(env_id, "features"):
                b = BASELINES[name]
                option_grid = b.law.option_grids
                extras = [dict(zip(option_grid, v, strict=True)) for v in itertools.product(*option_grid.values())]
                candidates = []
                for extra in extras:
                    make = lambda g, b=b, t=template, e=extra: b.policy(t, g, **e)  # noqa: E731
                    tuned = tune_gain(
                        make, GRIDS[b.law.grid], name, tier, tuning_episodes, env_id=env_id, env_kwargs=env_kwargs
                    )
                    candidates.append((tuned, extra))
                # the same rule across the options (ties: the first, the smaller option)
                tuned, extra = max(candidates, key=lambda c: preference(c[0]))
                gain = tuned["gain"]
                shown_extra = "".join(f", {k} {v:g}" for k, v in extra.items())
                label = f"{name} (gain {gain:g}{shown_extra}, tuned: {100 * tuned['success']:.0f} %)"
                policy = b.policy(template, gain, **extra)
                recs = evaluate_batch(
                    policy, label, [(tier, env_kwargs)], episodes, EVAL_SEED_BASE + seed, env_id=env_id
                )[0]
                records += [replace(r, tier=f"{env_id[9:]}:{shown}") for r in recs]
                m = summarize(recs)
                failures = ", ".join(f"{k} {v}" for k, v in sorted(m["failures"].items(), key=lambda kv: -kv[1]))
                interval = f"{100 * m['success']:.1f} [{100 * m['wilson_low']:.1f}, {100 * m['wilson_high']:.1f}]"
                rows.append(
                    [
                        env_id[9:],
                        shown,
                        label,
                        interval,
                        fmt(m["steps_median"], ".0f"),
                        fmt(m["error_p50"], ".2f"),
                        failures or "-",
                    ]
                )
            template.close()
    (out / "features").mkdir(parents=True, exist_ok=True)
    write_text(out / "features" / "episodes.csv", episodes_csv(records))
    cases = reference_cases()
    write_text(out / "features" / "reference_cases.json", json.dumps(cases, indent=1) + "\n")
    table = markdown(
        ["env", "tier", "policy", "success % [95 % Wilson]", "steps p50", "final error p50 (px)", "failures"], rows
    )
    report = "\n".join(
        [
            "# The other visual features",
            "",
            f"{episodes} episodes per row, seeds {EVAL_SEED_BASE + seed} + i (the env part's starts); each baseline "
            f"tuned over the gain grid {GRIDS['gain']} (the photometric law over {GRIDS['photometric_gain']} and its "
            f"damping mu over {list(LAWS['photometric'].option_grids['mu'])}) on "
            f"{tuning_episodes} tuning episodes (seeds {TUNING_SEED} + i) of its tier. Success is the corners' pixel "
            "error within tolerance, as PointServo's. The photometric rows' `near` tier (LOCAL_TIERS: +-5 cm, "
            "+-20 deg about the optical axis, +-5 deg tilt) is a direct method's basin; the nominal tier's starts "
            "mostly lie outside it.",
            "",
            table,
            "",
            "## Reference cases",
            "",
            markdown(
                ["case", "setting", "control updates", "result"],
                [[str(c["case"]), str(c["setting"]), str(c["iterations"]), str(c["result"])] for c in cases],
            ),
        ]
    )
    write_text(out / "features" / "report.md", report + "\n")
    return report


def reference_cases() -> list[dict[str, object]]:
    """ViSP's moment-polygon and photometric examples, run here (the kinematic camera, dt = 0.04 s): the
    moments exact from the projected polygon and from MuJoCo's binary image, the photometric images by
    OpenCV's warping and by MuJoCo's textured plane."""
    from ibvs_gym.arm.textured_plane import MujocoPlaneRenderer, region_renderer
    from ibvs_gym.controllers.law import servo_law
    from ibvs_gym.controllers.photometric import photometric_twist
    from ibvs_gym.features.lines import plane_in_camera
    from ibvs_gym.features.moments import (
        image_moments,
        inverse_depth_plane,
        moment_features,
        moment_features_interaction_matrix,
        polygon_moments,
    )
    from ibvs_gym.features.photometric import (
        PlaneRenderer,
        image_gradients,
        luminance,
        luminance_interaction_matrix,
    )

    def visp_pose(t: list[float], thetau_deg: list[float]) -> np.ndarray:
        return se3.from_translation_thetau(np.array(t), np.radians(thetau_deg))

    def moved(T: np.ndarray, twist: np.ndarray) -> np.ndarray:
        return se3.inverse(se3.exp(twist * 0.04)) @ T

    def angle_deg(T: np.ndarray) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))

    def pose_error(T: np.ndarray, T_star: np.ndarray) -> str:
        return f"{1000 * float(np.abs(T[:3, 3] - T_star[:3, 3]).max()):.3f} mm, {angle_deg(T):.3f} deg"

    rect = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [0.2, 0.1, 0.0], [-0.2, 0.1, 0.0]])
    K_moments = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
    binary = region_renderer(K_moments, 640, 480, (0.4, 0.2))

    def polygon(T: np.ndarray, order: int) -> np.ndarray:
        return polygon_moments(desired_features(rect, T)[0], order)

    def rendered(T: np.ndarray, order: int) -> np.ndarray:
        return image_moments(binary.render(T) > 127, K_moments, order)

    T_star = visp_pose([0, 0, 1.0], [0, 0, 0])
    start = se3.inverse(visp_pose([-0.1, -0.1, 1.5], [-20, -20, -30]))[:3, 3]
    straight = float(np.linalg.norm(start - se3.inverse(T_star)[:3, 3]))
    cases: list[dict[str, object]] = []
    for moments, source in (
        (polygon, "exact, the projected polygon"),
        (rendered, "MuJoCo's 640 x 480 binary image, f 600 px"),
    ):
        a_star = moments(T_star, 0)[0, 0]
        s_star = moment_features(moments(T_star, 3), a_star, 1.0)
        T = visp_pose([-0.1, -0.1, 1.5], [-20, -20, -30])
        path, updates, e = 0.0, 0, np.ones(6)
        while updates < 1500:
            M = moments(T, 4)
            e = moment_features(M, a_star, 1.0) - s_star
            if e @ e < 1e-8:
                break
            L = moment_features_interaction_matrix(M, inverse_depth_plane(plane_in_camera(T)), a_star, 1.0)
            T_next = moved(T, servo_law(e, L, interaction="current", gain=0.4))
            path += float(np.linalg.norm(se3.inverse(T_next)[:3, 3] - se3.inverse(T)[:3, 3]))
            T, updates = T_next, updates + 1
        cases.append(
            {
                "case": f"ViSP servoMomentPolygon (0.4 x 0.2 m rectangle; moments {source})",
                "setting": "start (-0.1, -0.1, 1.5 m, theta u (-20, -20, -30) deg), goal 1 m parallel; x_n, y_n, a_n, "
                "s_x, s_y, alpha; L current, lambda 0.4; stop at ||e||^2 < 1e-8",
                "iterations": updates,
                "result": f"camera path {path:.3f} m (straight line {straight:.3f} m); ||e||^2 {float(e @ e):.2g}; "
                f"final error {pose_error(T, T_star)}",
            }
        )
    binary.close()
    K = np.array([[870.0, 0, 160.0], [0, 870.0, 120.0], [0, 0, 1]])
    for renderer, source in (
        (PlaneRenderer(K, 320, 240), "OpenCV's warping"),
        (MujocoPlaneRenderer(K, 320, 240), "MuJoCo's textured plane"),
    ):
        I_star = renderer.render(T_star)
        L_star = luminance_interaction_matrix(*image_gradients(I_star), K, 1.0)
        T = visp_pose([0, 0, 1.2], [15, -5, 20])
        ssd, updates = math.inf, 0
        for updates in range(400):  # ViSP counts its iterations from 1: update k is its iteration k + 1
            e = luminance(renderer.render(T)) - luminance(I_star)
            ssd = float(e @ e)
            if ssd < 1e4:
                break
            T = moved(T, photometric_twist(e, L_star, 30.0, 0.01 if updates + 1 <= 90 else 1e-4))
        getattr(renderer, "close", lambda: None)()
        cases.append(
            {
                "case": f"ViSP photometricVisualServoing (scikit-image's camera texture, 320 x 240; {source})",
                "setting": "K (870, 870, 160, 120), plane at 1 m, start (0, 0, 1.2 m, theta u (15, -5, 20) deg); "
                "lambda 30, Levenberg-Marquardt mu 0.01 then 1e-4 after 90 iterations; stop at SSD < 1e4",
                "iterations": updates,
                "result": f"SSD {ssd:.0f}; final error {pose_error(T, T_star)}",
            }
        )
    return cases
