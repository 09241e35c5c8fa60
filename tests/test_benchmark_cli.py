"""The benchmark's output folder is replaced as a whole: never mixed, never half-written."""

import re
import stat

import pytest


def _run(cli, out, seed):
    return cli.main(["--parts", "analytic", "--episodes", "2", "--seed", str(seed), "--out", str(out)])


def test_a_failed_run_leaves_the_previous_results_untouched(tmp_path, monkeypatch, benchmark_cli, capsys):
    out = tmp_path / "results"
    assert _run(benchmark_cli, out, 0) == 0
    first = (out / "analytic" / "report.md").read_text()
    assert "--seed 0" in first and stat.S_IMODE(out.stat().st_mode) & 0o055  # not left at mkdtemp's 0700

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(benchmark_cli, "env_part", fail)
    with pytest.raises(OSError, match="disk full"):
        benchmark_cli.main(["--parts", "analytic,env", "--episodes", "2", "--seed", "1", "--out", str(out)])
    assert "--seed 1" in capsys.readouterr().out  # the computed report was printed before anything failed
    assert (out / "analytic" / "report.md").read_text() == first  # the old run, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # no partial folder left behind


def test_a_new_run_replaces_the_whole_folder(tmp_path, benchmark_cli):
    out = tmp_path / "results"
    out.mkdir()
    (out / "stale.txt").write_text("from another run")
    assert _run(benchmark_cli, out, 1) == 0
    assert not (out / "stale.txt").exists()
    assert "--seed 1" in (out / "analytic" / "report.md").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_the_output_folder_is_created_before_any_computation(tmp_path, monkeypatch, benchmark_cli):
    """So an unwritable --out fails at once instead of after the computation (root cannot test the
    read-only folder itself: it writes anywhere)."""
    out = tmp_path / "results"
    seen = []

    def analytic_part(episodes, seed, stage):
        seen.append(stage.exists() and stage.parent == tmp_path and stage.name.startswith(".results.partial-"))
        return "report"

    monkeypatch.setattr(benchmark_cli, "analytic_part", analytic_part)
    assert _run(benchmark_cli, out, 0) == 0
    assert seen == [True]


def test_the_arm_part_reports_every_env_tier_and_baseline(tmp_path, benchmark_cli):
    """Two episodes a row: one row per (env, tier, tuned baseline), the mink and rendered-features rows, each row's
    successes and failures by reason adding up to its episodes, the episodes in arm/episodes.csv."""
    report = benchmark_cli.arm_part(2, 0, tmp_path, {}, None)
    rows = [line.split("|")[1:-1] for line in report.splitlines() if line.startswith("| ") and "---" not in line][1:]
    expected = sum(len(tiers) * len(names) for tiers, names in benchmark_cli.ARM_ENVS.values()) + 3  # rendered, mink x2
    assert len(rows) == expected
    for row in rows:
        cells = [c.strip() for c in row]
        success = float(cells[3].split()[0])
        failures = sum(int(c) for c in cells[6:])
        assert round(success / 50) + failures == 2, cells
    assert {c.strip() for r in rows for c in r[:1]} == {"ArmServo-v0", "EyeToHand-v0"}
    lines = (tmp_path / "arm" / "episodes.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 2 * expected


def test_the_features_part_tunes_then_reports_every_env_tier_and_baseline(tmp_path, benchmark_cli, monkeypatch):
    """Three episodes a row after a 10-episode tuning over two gains, on two tiers of every env (the photometric
    env's second with env kwargs): one row per (env, tier, baseline), the gain it names one of its grid's (the
    photometric law's mu one of its grid's), its episodes in features/episodes.csv; the four reference cases
    (the moments exact and from MuJoCo's binary image, the photometric images warped and from MuJoCo)."""
    from ibvs_gym.tuning import GRIDS

    monkeypatch.setitem(GRIDS, "gain", [1.0, 4.0])
    monkeypatch.setitem(GRIDS, "photometric_gain", [16.0, 40.0])
    monkeypatch.setitem(benchmark_cli.FEATURE_OPTION_GRIDS, "ibvs_gym/PhotometricServo-v0", {"mu": [0.01, 1.0]})
    small = {
        k: (("nominal", ("near", {"image_noise": 2.0}) if "Photometric" in k else "noisy"), cls, rows, *grid)
        for k, (_, cls, rows, *grid) in benchmark_cli.FEATURE_ENVS.items()
    }
    monkeypatch.setattr(benchmark_cli, "FEATURE_ENVS", small)
    report = benchmark_cli.features_part(3, 0, tmp_path, tuning_episodes=10)
    table, cases = report.split("## Reference cases")
    rows = [line.split("|")[1:-1] for line in table.splitlines() if line.startswith("| ") and "---" not in line][1:]
    case_rows = [line for line in cases.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(case_rows) == 4 and "| 553 " in case_rows[0], case_rows  # the moment-polygon case's updates
    assert "binary image" in case_rows[1] and "MuJoCo's textured plane" in case_rows[3]
    expected = sum(len(tiers) * len(names) for tiers, _, names, *_ in small.values())
    assert len(rows) == expected
    for row in rows:
        gain = float(re.search(r"\(gain ([^,]+), ", row[2]).group(1))
        assert gain in GRIDS["photometric_gain" if "Photometric" in row[0] else "gain"], row
        if "Photometric" in row[0]:  # tuned with its damping
            assert float(re.search(r", mu ([^,]+), tuned", row[2]).group(1)) in (0.01, 1.0), row
    assert any(r[1].strip() == "near, image noise 2.0" for r in rows)
    lines = (tmp_path / "features" / "episodes.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 3 * expected
