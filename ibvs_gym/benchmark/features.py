"""Part 5, ``features``: the other visual features' envs, each baseline tuned there first."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ibvs_gym._io import shipped_path, write_text
from ibvs_gym.baselines import BASELINES, benchmarked
from ibvs_gym.benchmark.common import EVAL_SEED_BASE, episodes_csv, fmt, markdown
from ibvs_gym.benchmark.runner import Runner
from ibvs_gym.envs.appearance import HELD_OUT_TEXTURES
from ibvs_gym.evaluation import evaluate_job, stateless, summarize
from ibvs_gym.geometry import se3
from ibvs_gym.sim import desired_features

#: The features part's suite: each env of the other visual features with its tiers (a tier, or (tier, env
#: kwargs)). Its rows are the registry's features-part baselines whose law runs on the env
#: (``baselines.benchmarked(env, "features")``), each tuned here over its law's grid (``Law.grid``, with the
#: options of ``Law.option_grids``). The homography-based law works on PointServo-v0's own points.
FEATURE_TIERS = ("nominal", "large_rotation", "fov_critical", "noisy")


#: The keypoint envs' appearance tiers (``envs.appearance``), on the nominal starts: textures no shipped learner
#: trained on (they saw the ``camera`` image alone), a lighting change, and PointServo's occluder painted into
#: the image (the occluded_noisy tier's disc).
APPEARANCE_TIERS: tuple[tuple[str, dict], ...] = (
    ("nominal", {"texture": HELD_OUT_TEXTURES}),
    ("nominal", {"lighting": 0.5}),
    ("nominal", {"occluder": 0.15}),
)
#: KeypointServo-v0 on the textured steps (``envs.keypoint_servo``'s ``scene="steps"``), the relief_noisy
#: tier's target, on the nominal starts, the front end fitting the essential matrix (the scene's own model; a
#: homography keeps about one level's matches there, tests/test_steps_scene.py), tuned as a tier of its own.
STEPS_TIERS: tuple[tuple[str, dict], ...] = (("nominal", {"scene": "steps", "model": "essential"}),)
#: Its image variant on the same steps (no front end, so no model), from the near starts, its direct law's basin:
#: the photometric law's interaction matrix takes every pixel at the plane's depth, which the relief breaks.
IMAGE_STEPS_TIERS: tuple[tuple[str, dict], ...] = (("near", {"scene": "steps"}),)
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
    # pattern matching: the point task seen through a keypoint front end (ORB at 160 x 120), the nominal
    # starts and the large rotations about the optical axis, then the nominal starts under appearance changes
    # (APPEARANCE_TIERS), and on the steps, a relief no plane holds (STEPS_TIERS)
    "ibvs_gym/KeypointServo-v0": ("nominal", "large_rotation", *APPEARANCE_TIERS, *STEPS_TIERS),
    # its image variant: the photometric law on the same scene and camera (a direct method: nominal and near),
    # the same appearance changes, and the steps (IMAGE_STEPS_TIERS)
    "ibvs_gym/KeypointServoImages-v0": ("nominal", "near", *APPEARANCE_TIERS, *IMAGE_STEPS_TIERS),
}

#: The most episodes a row (and a tuning grid point) of these envs gets: their observation costs a render (and
#: a keypoint front end: ~3 ms a step on one core, ``make speed``), so the full suite keeps its time.
EPISODE_CAPS = {"ibvs_gym/KeypointServo-v0": 40, "ibvs_gym/KeypointServoImages-v0": 40}


#: The shipped policies trained on a features-part env (their folder of ``checkpoints/``, with its manifest): the
#: part runs them on that env's tiers beside its baselines.
LEARNED_CHECKPOINTS = {
    "ibvs_gym/KeypointServo-v0": shipped_path("checkpoints", "KeypointServo-v0"),
    "ibvs_gym/KeypointServoImages-v0": shipped_path("checkpoints", "KeypointServoImages-v0"),
}


def learned_of(env_id: str, max_seeds: int | None = None) -> dict[str, list[tuple[int, object]]]:
    """{algorithm: [(seed, predictor), ...]} of the policies shipped for ``env_id`` (none without a folder)."""
    from ibvs_gym.rl.shipped import load_policies

    folder = LEARNED_CHECKPOINTS.get(env_id)
    if folder is None or not (folder / "manifest.json").exists():
        return {}
    return {algo: seeds[:max_seeds] for algo, seeds in load_policies(folder).items()}


def episodes_of(env_id: str, episodes: int) -> int:
    """The episodes a row of ``env_id`` gets when the part asks ``episodes`` (``EPISODE_CAPS``)."""
    return min(episodes, EPISODE_CAPS.get(env_id, episodes))


#: The tuning episodes of the features part's tables (``agents/tune_baselines.py --env``'s default there).
FEATURE_TUNING_EPISODES = 100


#: What a tuned table's choice depends on when the table does not list its sources (``depends_on``, written by
#: ``agents/tune_baselines.py``): where a change makes the table stale (``_io.changed_since``).
TUNING_INPUTS = ("ibvs_gym/controllers", "ibvs_gym/features", "ibvs_gym/envs", "ibvs_gym/policies",
                 "ibvs_gym/plants", "ibvs_gym/sim", "ibvs_gym/geometry", "ibvs_gym/camera.py", "ibvs_gym/arm",
                 "ibvs_gym/baselines.py", "ibvs_gym/tuning.py", "ibvs_gym/evaluation.py")  # fmt: skip


def tier_label(tier: str, env_kwargs: dict | None) -> str:
    """The name of a features-part tier entry in the tables: the tier, then its env kwargs ("near, image
    noise 5.0")."""

    def value(v: object) -> str:
        return "/".join(str(x) for x in v) if isinstance(v, tuple | list) else str(v)

    return ", ".join([tier, *(f"{k.replace('_', ' ')} {value(v)}" for k, v in (env_kwargs or {}).items())])


def tuned_on(env_id: str, tier: str, env_kwargs: dict | None) -> str:
    """The tier label whose tuned gains a features-part entry runs at: its own, but for the keypoint envs'
    appearance tiers (``APPEARANCE_TIERS``), whose laws keep the gains tuned on their tier's nominal appearance,
    zero-shot as the shipped learners, which trained on it too."""
    entry = (tier, env_kwargs)
    if env_id in ("ibvs_gym/KeypointServo-v0", "ibvs_gym/KeypointServoImages-v0") and entry in APPEARANCE_TIERS:
        return tier_label(tier, None)
    return tier_label(tier, env_kwargs)


def suite_entries(env_id: str) -> list[tuple[str, dict | None]]:
    """The features part's (tier, env kwargs) entries of ``env_id`` (``FEATURE_ENVS``)."""
    return [(e, None) if isinstance(e, str) else e for e in FEATURE_ENVS[env_id]]


def table_note(env_id: str) -> str:
    """Where ``env_id``'s tuned gains come from, and whether the code has changed since they were tuned."""
    from ibvs_gym._io import changed_since
    from ibvs_gym.baselines import table_provenance, tuned_path

    if not tuned_path(env_id, "features").exists():
        return f"- {env_id[9:]}: no tuned table (`agents/tune_baselines.py --part features --env {env_id}`): untuned."
    p = table_provenance(env_id, "features")
    note = f"- {env_id[9:]}: `{p['command']}` at commit {p['commit']}, {p['episodes']} episodes (seeds {p['seed']} + i)"
    # the sources the tuning run loaded, as its table recorded them; an older table: the whole of TUNING_INPUTS
    deps = p.get("depends_on")
    changed = changed_since(p["commit"], tuple(deps) if isinstance(deps, list) and deps else TUNING_INPUTS)
    if changed:
        note += (f"; **stale**: {len(changed)} files it depends on changed since ({', '.join(changed[:3])}"
                 f"{', ...' if len(changed) > 3 else ''}): re-run it")  # fmt: skip
    return note + "."


def features_part(
    episodes: int,
    seed: int,
    out: Path,
    tiers: list[str] | None = None,
    runner: Runner | None = None,
    learned: bool = True,
    max_seeds: int | None = None,
) -> str:
    """The other visual features' envs: each baseline at the gain (and options) tuned for its env and tier
    entry by ``agents/tune_baselines.py --env <env>`` (``ibvs_gym/data/tuned_baselines_<env>.json``; an entry
    with none runs untuned, at the registry's gain), evaluated on the evaluation seeds, on each env's tiers
    (or ``tiers``), and with ``learned`` the policies shipped for an env (``LEARNED_CHECKPOINTS``, at most
    ``max_seeds`` each) on the same starts; returns the markdown report. No tuning runs here."""
    from ibvs_gym.baselines import has_tuned, tuned_row
    from ibvs_gym.controllers.gains import gain_from_json
    from ibvs_gym.evaluation import vector_env

    rows, records, notes = [], [], []
    jobs: list[tuple] = []  # evaluate_job's arguments
    kinds: list[tuple[str, str]] = []  # each job's ("baseline", name) or ("learned", algo)
    templates = []
    shown_of: list[tuple[str, str, str]] = []  # (env, tier as shown, label) of each job
    sources: dict[tuple[str, str], str] = {}  # (env, tier as shown) -> the tier whose tuned gains it runs at
    for env_id in FEATURE_ENVS:
        notes.append(table_note(env_id))
        mine = learned_of(env_id, max_seeds) if learned else {}
        n = episodes_of(env_id, episodes)
        entries = suite_entries(env_id) if tiers is None else [(t, None) for t in tiers]
        for tier, env_kwargs in entries:
            shown = tier_label(tier, env_kwargs)
            source = sources[(env_id, shown)] = tuned_on(env_id, tier, env_kwargs)
            where = "tuned" if source == shown else f"tuned on {source}"
            template = vector_env(1, tier, 250, env_kwargs, env_id=env_id)
            for name in benchmarked(env_id, "features"):
                b = BASELINES[name]
                if has_tuned(name, source, env_id):
                    tuned = tuned_row(name, source, env_id)
                    gain, extra = gain_from_json(tuned["gain"]), tuned["options"]
                    shown_extra = "".join(f", {k} {v:g}" for k, v in extra.items())
                    label = f"{name} (gain {gain:g}{shown_extra}, {where}: {100 * tuned['success']:.0f} %)"
                else:
                    gain, extra = b.gain, {}
                    label = f"{name} (untuned, gain {gain:g})"
                policy = b.policy(template, gain, **extra)
                jobs.append((policy, label, [(tier, env_kwargs)], n, EVAL_SEED_BASE + seed, False, env_id))
                shown_of.append((env_id, shown, label))
                kinds.append(("baseline", name))
            for algo, seeds in mine.items():
                for k, policy in seeds:
                    label = f"{algo} seed {k} (trained on {env_id[9:]})"
                    jobs.append(
                        (policy, label, [(tier, env_kwargs)], n, EVAL_SEED_BASE + seed, stateless(policy), env_id)
                    )
                    shown_of.append((env_id, shown, label))
                    kinds.append(("learned", algo))
            templates.append(template)
    try:  # the templates stay open until their policies have run
        batches = (runner or Runner()).map(
            evaluate_job, jobs, "features part", [f"{e[9:]} {shown} {label}" for e, shown, label in shown_of]
        )
    finally:
        for template in templates:
            template.close()
    outcomes: dict[tuple[str, str], dict[tuple[str, str], list]] = {}  # (env, tier) -> {kind: [records, ...]}
    for (env_id, shown, label), kind, batch in zip(shown_of, kinds, batches, strict=True):
        recs = batch[0]
        outcomes.setdefault((env_id, shown), {}).setdefault(kind, []).append(recs)
        records += [replace(r, tier=f"{env_id[9:]}:{shown}") for r in recs]
        m = summarize(recs)
        failures = ", ".join(f"{k} {v}" for k, v in sorted(m["failures"].items(), key=lambda kv: -kv[1]))
        interval = f"{100 * m['success']:.1f} [{100 * m['wilson_low']:.1f}, {100 * m['wilson_high']:.1f}]"
        steps, error = fmt(m["steps_median"], ".0f"), fmt(m["error_p50"], ".2f")
        rows.append([env_id[9:], shown, label, interval, steps, error, failures or "-"])
    (out / "features").mkdir(parents=True, exist_ok=True)
    write_text(out / "features" / "episodes.csv", episodes_csv(records))
    cases = reference_cases()
    write_text(out / "features" / "reference_cases.json", json.dumps(cases, indent=1) + "\n")
    versus = learned_versus_best(outcomes, sources)
    table = markdown(
        ["env", "tier", "policy", "success % [95 % Wilson]", "steps p50", "final error p50 (px)", "failures"], rows
    )
    capped = [f"{e[9:]}'s {episodes_of(e, episodes)}" for e in FEATURE_ENVS if episodes_of(e, episodes) < episodes]
    caps = f" ({', '.join(capped)}: a render a step, and for the keypoints a front end)" if capped else ""
    report = "\n".join(
        [
            "# The other visual features",
            "",
            f"{episodes} episodes per row{caps}, seeds {EVAL_SEED_BASE + seed} + i (the env part's starts); each "
            "baseline at the gain tuned for its env and tier by `agents/tune_baselines.py --env <env>` (the tables "
            "`ibvs_gym/data/tuned_baselines_<env>.json`: each law's grid, with its options, on tuning episodes of "
            "their own; the photometric law's gain is tuned with its damping mu), and the policies shipped for an env "
            "(`checkpoints/<env>`), a row per seed. Success is the corners' pixel "
            "error within tolerance, as PointServo's. The photometric rows' `near` tier (LOCAL_TIERS: +-5 cm, "
            "+-20 deg about the optical axis, +-5 deg tilt) is a direct method's basin; the nominal tier's starts "
            "mostly lie outside it. The keypoint envs' appearance tiers (held-out textures, lighting, occluder) run "
            'every law at the gains tuned on the nominal tier\'s appearance ("tuned on nominal"), zero-shot as the '
            "shipped learners, which trained on it too. The tables:",
            "",
            *notes,
            "",
            table,
            *(["", "## Learned against the best tuned baseline", "", versus] if versus else []),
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


#: The margin and the per-seed p-value a learned algorithm must beat the best tuned baseline by (the goal's).
AHEAD_POINTS, AHEAD_P = 10.0, 0.01


def learned_versus_best(
    outcomes: dict[tuple[str, str], dict[tuple[str, str], list]], sources: dict[tuple[str, str], str] | None = None
) -> str:
    """The markdown table of each learned algorithm against the best tuned baseline of its env and tier (chosen
    on the tuning episodes by the tuning's rule: max success, then min mean steps; on the tier ``sources`` names
    for it, ``tuned_on``'s, by default its own), on the same test episodes: the success of both, and per
    training seed the exact one-sided McNemar test that the seed solves more episodes than the baseline;
    "ahead" needs the mean over seeds AHEAD_POINTS ahead and every seed's p below AHEAD_P. Empty when no env
    has learned policies."""
    from ibvs_gym.baselines import has_tuned, tuned_row
    from ibvs_gym.stats import per_seed_mcnemar

    lines = []
    for (env_id, shown), kinds in outcomes.items():
        source = (sources or {}).get((env_id, shown), shown)
        names = [k[1] for k in kinds if k[0] == "baseline" and has_tuned(k[1], source, env_id)]
        learned = [k[1] for k in kinds if k[0] == "learned"]
        if not names or not learned:
            continue
        scores = {n: tuned_row(n, source, env_id) for n in names}
        best = max(names, key=lambda n: (scores[n]["success"], -scores[n]["steps_mean"]))
        base_recs = kinds[("baseline", best)][0]
        base = np.array([r.success for r in base_recs], dtype=float)
        for algo in learned:
            if any([r.seed for r in recs] != [r.seed for r in base_recs] for recs in kinds[("learned", algo)]):
                raise RuntimeError(f"{env_id} {shown}: {algo}'s episodes are not the baseline's: no paired test")
            S = np.array([[r.success for r in recs] for recs in kinds[("learned", algo)]], dtype=float)
            tests = per_seed_mcnemar(S, base, alternative="greater")
            diff = 100 * (S.mean() - base.mean())
            ahead = diff >= AHEAD_POINTS and all(p < AHEAD_P for _, _, p in tests)
            lines.append([
                env_id[9:], shown, algo,
                f"{best} ({100 * scores[best]['success']:.0f} % tuning{'' if source == shown else ' on ' + source})",
                f"{len(S)} x {S.shape[1]}", f"{100 * S.mean():.1f}", f"{100 * base.mean():.1f}", f"{diff:+.1f}",
                f"{max(p for _, _, p in tests):.3g}", "ahead" if ahead else "not ahead",
            ])  # fmt: skip
    if not lines:
        return ""
    head = ["env", "tier", "learned", "best tuned baseline", "seeds x episodes", "learned success %",
            "baseline success %", "difference (points)", "largest per-seed p (McNemar, one-sided)",
            f"verdict (+{AHEAD_POINTS:g} points, every seed p < {AHEAD_P:g})"]  # fmt: skip
    return markdown(head, lines)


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
