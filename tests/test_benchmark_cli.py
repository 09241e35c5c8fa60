"""The benchmark's output folder: never mixed, never half-written, never a stranger's file lost."""

import json
import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ibvs_gym.benchmark import arm, cli, features, point_env

ROOT = Path(__file__).resolve().parent.parent


def _run(cli, out, seed, parts="analytic"):
    return cli.main(["--parts", parts, "--episodes", "2", "--seed", str(seed), "--out", str(out)])


def _beside(tmp_path):
    """What lies beside --out other than the lock file."""
    return sorted(p.name for p in tmp_path.iterdir() if p.name != ".results.lock")


def test_a_failed_run_leaves_the_previous_results_untouched(tmp_path, monkeypatch, capsys):
    out = tmp_path / "results"
    assert _run(cli, out, 0) == 0
    first = (out / "analytic" / "report.md").read_text()
    assert "--seed 0" in first and stat.S_IMODE(out.stat().st_mode) & 0o055  # not left at mkdtemp's 0700

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(cli, "env_part", fail)
    with pytest.raises(OSError, match="disk full"):
        cli.main(["--parts", "analytic,env", "--episodes", "2", "--seed", "1", "--out", str(out)])
    assert "--seed 1" in capsys.readouterr().out  # the computed report was printed before anything failed
    assert (out / "analytic" / "report.md").read_text() == first  # the old run, whole
    assert _beside(tmp_path) == ["results"]  # no partial folder left behind


def _fake_part(name):
    def part(episodes, seed, out, *args, **kwargs):
        (out / name).mkdir(parents=True, exist_ok=True)
        (out / name / "report.md").write_text(f"{name} seed {seed}\n")
        return f"# {name}\n\nseed {seed}"

    return part


def test_the_timing_line_is_the_one_the_suite_timer_reads(tmp_path, monkeypatch, capsys):
    """benchmarks/suite_time.py reads the CLI's last line ("wrote ... in N s on ..."): it must find it, with
    the run's seconds, in what the CLI prints."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import suite_time

    fake = _fake_part("features")

    def slow(*args, **kwargs):  # a part that takes a measurable while
        time.sleep(0.3)
        return fake(*args, **kwargs)

    monkeypatch.setattr(cli, "features_part", slow)
    assert _run(cli, tmp_path / "results", 0, "features") == 0
    found = suite_time.LINE.search(capsys.readouterr().err)
    assert found is not None and 0.3 <= float(found["seconds"]) < 600 and "features" in found[0]


def test_a_run_replaces_only_the_parts_it_ran(tmp_path, monkeypatch):
    """--parts features after a run of analytic and features keeps the analytic part and replaces the
    features part; the manifest says which run wrote which part."""
    out = tmp_path / "results"
    monkeypatch.setattr(cli, "features_part", _fake_part("features"))
    assert _run(cli, out, 0, "analytic,features") == 0
    analytic = (out / "analytic" / "report.md").read_text()
    assert (out / "features" / "report.md").read_text() == "features seed 0\n"
    assert _run(cli, out, 7, "features") == 0
    assert (out / "analytic" / "report.md").read_text() == analytic and "--seed 0" in analytic
    assert (out / "features" / "report.md").read_text() == "features seed 7\n"
    manifest = json.loads((out / ".ibvs-gym-results.json").read_text())
    assert set(manifest["parts"]) == {"analytic", "features", "summary"}
    assert "7" in manifest["parts"]["features"]["argv"] and "7" not in manifest["parts"]["analytic"]["argv"]
    assert manifest["parts"]["features"]["files"] == ["features/report.md"]
    assert (
        manifest["parts"]["summary"]["files"] == ["summary.json", "summary.md"]
        and "7" in manifest["parts"]["summary"]["argv"]
    )  # the last run's summary replaced the first one's
    summary = (out / "summary.md").read_text()
    assert "parts features (the folder also keeps analytic from earlier runs" in summary
    assert json.loads((out / "summary.json").read_text())["kept_from_earlier_runs"] == ["analytic"]
    assert _beside(tmp_path) == ["results"]


def test_the_summary_at_the_top_gives_the_verdicts_first(tmp_path, monkeypatch):
    """summary.md: the result in brief (the env part's goal check) before the parts and their times;
    summary.json the same run's record with the goal check's results."""
    out = tmp_path / "results"
    verdict = "- **nominal**: goal met by no learned algorithm. Best tuned baseline X."

    def env(episodes, seed, stage, *args):
        (stage / "env").mkdir(parents=True, exist_ok=True)
        (stage / "env" / "report.md").write_text("# env\n")
        (stage / "env" / "goal.json").write_text('[{"tier": "nominal", "met": false}]')
        return "# env\n", []

    monkeypatch.setattr(cli, "env_part", env)
    monkeypatch.setattr(cli, "summary_report", lambda results, commit: f"# The result in brief\n\n{verdict}\n")
    assert cli.main(["--parts", "env", "--no-learned", "--out", str(out)]) == 0
    text = (out / "summary.md").read_text()
    assert text.startswith("# The benchmark's result\n\ncommit ")
    assert text.index("## The result in brief") < text.index(verdict) < text.index("## The parts")
    assert re.search(r"^- `env/report.md`: [0-9.]+ s$", text, flags=re.M)
    record = json.loads((out / "summary.json").read_text())
    assert record["goal"] == [{"tier": "nominal", "met": False}] and set(record["parts"]) == {"env"}


def test_a_quick_run_says_so_under_every_heading_and_never_writes_the_readme(tmp_path, monkeypatch, capsys):
    """--quick marks every report it writes as a smoke run (under its heading), and refuses --readme."""
    out = tmp_path / "results"

    def analytic(episodes, seed, out, *args):
        (out / "analytic").mkdir(parents=True, exist_ok=True)
        (out / "analytic" / "report.md").write_text(f"# Analytic\n\n{episodes} episodes\n")
        return "# Analytic"

    monkeypatch.setattr(cli, "features_part", _fake_part("features"))
    monkeypatch.setattr(cli, "analytic_part", analytic)
    assert cli.main(["--quick", "--parts", "analytic,features", "--out", str(out)]) == 0
    lines = (out / "analytic" / "report.md").read_text().splitlines()
    assert lines[:3] == ["# Analytic", "", cli.QUICK_NOTE] and lines[-1] == "30 episodes"
    assert (out / "features" / "report.md").read_text().startswith(cli.QUICK_NOTE)  # a report without heading
    assert cli.main(["--parts", "analytic", "--episodes", "2", "--out", str(out)]) == 0
    assert cli.QUICK_NOTE not in (out / "analytic" / "report.md").read_text()
    readme = tmp_path / "README.md"
    readme.write_text("x\n")
    with pytest.raises(SystemExit) as exc:
        cli.main(["--quick", "--parts", "analytic", "--out", str(out), "--readme", str(readme)])
    assert exc.value.code == 2 and "never go into the README" in capsys.readouterr().err
    assert readme.read_text() == "x\n"


@pytest.mark.parametrize("where", ["inside", "nested", "folder"])
def test_a_file_the_benchmark_did_not_write_is_refused_and_kept(tmp_path, monkeypatch, capsys, where):
    """A user's notes.txt (at the top, beside a part's files, or a folder of theirs) makes the run refuse
    before it computes anything, naming the file; the file is still there."""
    out = tmp_path / "results"
    assert _run(cli, out, 0) == 0
    stranger = {
        "inside": out / "notes.txt",
        "nested": out / "analytic" / "notes.txt",
        "folder": out / "mine" / "notes.txt",
    }[where]
    stranger.parent.mkdir(exist_ok=True)
    stranger.write_text("mine")
    called = []
    monkeypatch.setattr(cli, "analytic_part", lambda *a: called.append(1) or "report")
    with pytest.raises(SystemExit) as exc:
        _run(cli, out, 1)
    assert exc.value.code == 2 and not called
    named = str(stranger.relative_to(out)) if where != "folder" else "mine"
    assert f"holds {named!r}" in capsys.readouterr().err
    assert stranger.read_text() == "mine" and "--seed 0" in (out / "analytic" / "report.md").read_text()


def test_a_folder_without_a_manifest_is_refused_unless_empty(tmp_path, capsys):
    out = tmp_path / "results"
    out.mkdir()
    assert _run(cli, out, 0) == 0  # an empty folder is fine
    (out / ".ibvs-gym-results.json").unlink()
    with pytest.raises(SystemExit):
        _run(cli, out, 1)
    assert "no .ibvs-gym-results.json" in capsys.readouterr().err
    assert (out / "analytic" / "report.md").exists()


@pytest.mark.parametrize("target", ["cwd", "parent", "home", "root", "file"])
def test_dangerous_outputs_are_refused(tmp_path, monkeypatch, capsys, target):
    """--out . would move the working directory aside and delete it: refused, as home, / and a file."""
    work = tmp_path / "work" / "sub"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    (tmp_path / "home").mkdir()
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (work / "data.txt").write_text("keep")
    out = {"cwd": ".", "parent": "..", "home": str(tmp_path / "home"), "root": "/", "file": "data.txt"}[target]
    with pytest.raises(SystemExit):
        _run(cli, out, 0)
    err = capsys.readouterr().err
    assert f"--out {Path(out).absolute()}" in err, err
    assert {
        "cwd": "working directory",
        "parent": "working directory",
        "home": "home folder",
        "root": "root",
        "file": "is a file",
    }[target] in err
    assert (work / "data.txt").read_text() == "keep" and sorted(p.name for p in work.iterdir()) == ["data.txt"]


def test_a_second_run_on_the_same_output_is_refused_while_the_first_holds_the_lock(tmp_path, capsys):
    out = tmp_path / "results"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time\n"
            f"fd = os.open({str(tmp_path / '.results.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, str(os.getpid()).encode())\n"
            "print('locked', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(SystemExit):
            _run(cli, out, 0)
        assert f"another benchmark run (pid {holder.pid})" in capsys.readouterr().err
        assert not out.exists()
    finally:
        holder.kill()
        holder.communicate()
    assert _run(cli, out, 0) == 0  # the lock died with its holder


def test_a_killed_run_strands_nothing(tmp_path):
    """SIGKILL a real run while it computes: --out keeps the previous results whole, and the next run
    removes the staging folder the killed one left."""
    out = tmp_path / "results"
    cmd = [sys.executable, str(ROOT / "agents" / "benchmark.py"), "--parts", "analytic", "--out", str(out)]
    subprocess.run([*cmd, "--episodes", "2", "--seed", "0"], check=True, capture_output=True)
    first = (out / "analytic" / "report.md").read_text()
    run = subprocess.Popen([*cmd, "--episodes", "100000"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".results.partial-*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(run.pid, signal.SIGKILL)
    run.wait()
    assert list(tmp_path.glob(".results.partial-*")), "the run was killed before it staged anything"
    assert (out / "analytic" / "report.md").read_text() == first
    for name in (".results.old-1234", ".results.partial-5678"):  # and what an older killed run left
        (tmp_path / name / "analytic").mkdir(parents=True)
    subprocess.run([*cmd, "--episodes", "2", "--seed", "3"], check=True, capture_output=True)
    assert _beside(tmp_path) == ["results"]
    assert "--seed 3" in (out / "analytic" / "report.md").read_text()


def test_the_output_folder_is_created_before_any_computation(tmp_path, monkeypatch):
    """So an unwritable --out fails at once instead of after the computation (root cannot test the
    read-only folder itself: it writes anywhere)."""
    out = tmp_path / "results"
    seen = []

    def analytic_part(episodes, seed, stage, runner):
        seen.append(stage.exists() and stage.parent == tmp_path and stage.name.startswith(".results.partial-"))
        return "report"

    monkeypatch.setattr(cli, "analytic_part", analytic_part)
    assert _run(cli, out, 0) == 0
    assert seen == [True]


def test_the_arm_part_reports_every_env_tier_and_baseline(tmp_path):
    """Two episodes a row: one row per (env, tier, tuned baseline), the mink and rendered-features rows, each row's
    successes and failures by reason adding up to its episodes, the episodes in arm/episodes.csv."""
    report = arm.arm_part(2, 0, tmp_path, {}, None)
    rows = [line.split("|")[1:-1] for line in report.splitlines() if line.startswith("| ") and "---" not in line][1:]
    from ibvs_gym.baselines import benchmarked

    # one row per (env, tier, baseline of the registry on that env), and the two mink rows and the rendered one
    expected = sum(len(tiers) * len(benchmarked(env)) for env, tiers in arm.ARM_ENVS.items()) + 3
    assert len(rows) == expected
    for row in rows:
        cells = [c.strip() for c in row]
        success = float(cells[3].split()[0])
        failures = sum(int(c) for c in cells[6:])
        assert round(success / 50) + failures == 2, cells
    assert {c.strip() for r in rows for c in r[:1]} == {"ArmServo-v0", "EyeToHand-v0"}
    lines = (tmp_path / "arm" / "episodes.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 2 * expected


@pytest.mark.slow  # 150 s: every feature env's tiers end to end (make test-slow runs it)
def test_the_features_part_reads_the_tuned_tables_and_reports_every_env_tier_and_baseline(tmp_path, monkeypatch):
    """Tables tuned here (10 episodes over two gains, the photometric law with two mu) on two tiers of every
    env (the photometric env's second with env kwargs), then three episodes a row: one row per (env, tier,
    baseline) at the table's gain (and mu), its episodes in features/episodes.csv, no tuning inside the
    part; a tier missing from a table runs untuned; the four reference cases (the moments exact and from
    MuJoCo's binary image, the photometric images warped and from MuJoCo)."""
    import dataclasses

    from ibvs_gym import baselines, tuning
    from ibvs_gym._io import changed_since, git_commit

    monkeypatch.setitem(tuning.GRIDS, "gain", [1.0, 4.0])
    monkeypatch.setitem(tuning.GRIDS, "photometric_gain", [16.0, 40.0])
    monkeypatch.setitem(tuning.GRIDS, "keypoint_gain", [1.0, 4.0])
    law = dataclasses.replace(baselines.LAWS["photometric"], option_grids={"mu": [0.01, 1.0]})
    monkeypatch.setitem(baselines._LAWS, "photometric", law)
    monkeypatch.setattr(baselines, "TUNED_PATH", tmp_path / "data" / "tuned_baselines.json")
    (tmp_path / "data").mkdir()
    small = {k: ("nominal", ("near", {"image_noise": 2.0}) if "Photometric" in k else "noisy")
             for k in features.FEATURE_ENVS}  # fmt: skip
    monkeypatch.setattr(features, "FEATURE_ENVS", small)
    chosen = {}
    for env_id in small:
        results = {}
        for tier, kw in features.suite_entries(env_id)[:1]:  # the first tier tuned, the second left untuned
            results[features.tier_label(tier, kw)] = tuning.tune(tier, None, 10, env_id=env_id, env_kwargs=kw,
                                                                 part="features")  # fmt: skip
        path = baselines.tuned_path(env_id, "features")
        path.write_text(json.dumps(tuning.table(results, 10, env_id, "test", git_commit())))
        chosen[env_id] = results
    calls = []
    monkeypatch.setattr(tuning, "tune_gain", lambda *a, **k: calls.append(1))  # nothing is tuned inside the part
    # the baselines alone (the shipped keypoint learners' rows: tests/test_sets.py)
    report = features.features_part(3, 0, tmp_path, learned=False)
    assert not calls
    table, cases = report.split("## Reference cases")
    rows = [line.split("|")[1:-1] for line in table.splitlines() if line.startswith("| ") and "---" not in line][1:]
    case_rows = [line for line in cases.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(case_rows) == 4 and "| 553 " in case_rows[0], case_rows  # the moment-polygon case's updates
    assert "binary image" in case_rows[1] and "MuJoCo's textured plane" in case_rows[3]
    expected = sum(len(tiers) * len(baselines.benchmarked(k, "features")) for k, tiers in small.items())
    # every feature env's baselines: 2 lines, 2 ellipses, 2 moments, 1, 2 stereo, 1, 7 keypoint laws, 1
    assert expected == 2 * 18
    assert len(rows) == expected
    for row in rows:
        env, tier, label = (c.strip() for c in row[:3])
        name = label.rsplit(" (", 1)[0]
        tuned = chosen[f"ibvs_gym/{env}"].get(tier, {}).get(name)
        if tuned is None:  # the second tier: not in the table
            assert label.endswith("(untuned, gain 1)"), row
            continue
        assert float(re.search(r"\(gain ([^,]+), ", label).group(1)) == tuned["gain"], row
        if "Photometric" in env:  # tuned with its damping
            assert float(re.search(r", mu ([^,]+), tuned", label).group(1)) == tuned["options"]["mu"], row
    assert any(r[1].strip() == "near, image noise 2.0" for r in rows)
    assert "LineServo-v0: `test` at commit" in report
    dirty = bool(changed_since(git_commit(), features.TUNING_INPUTS))  # uncommitted edits of the code tuned
    assert ("**stale**" in report) == dirty
    lines = (tmp_path / "features" / "episodes.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 3 * expected


def test_a_tuned_table_is_marked_stale_when_the_code_it_was_tuned_with_changed(tmp_path, monkeypatch):
    """The note names the files changed since the table's commit (here: the first commit of the project)."""
    from ibvs_gym import baselines
    from ibvs_gym._io import changed_since

    first = subprocess.run(["git", "rev-list", "--max-parents=0", "HEAD"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()[0][:12]  # fmt: skip
    assert changed_since(first, features.TUNING_INPUTS)  # the code has changed since the first commit
    assert changed_since("not a commit", features.TUNING_INPUTS) is None
    # git describe's form (a tag, commits since it, g<hash>), as git_commit gives on a tagged checkout
    assert changed_since(f"v0.1-3-g{first}-dirty", features.TUNING_INPUTS) == changed_since(
        first, features.TUNING_INPUTS
    )
    monkeypatch.setattr(baselines, "TUNED_PATH", tmp_path / "tuned_baselines.json")
    env_id = "ibvs_gym/LineServo-v0"
    table = {"commit": first, "command": "old", "episodes": 10, "seed": 0, "tiers": {}}
    baselines.tuned_path(env_id, "features").write_text(json.dumps(table))
    assert "**stale**" in features.table_note(env_id)
    baselines.tuned_path(env_id, "features").unlink()
    baselines._tuned_table.cache_clear()
    assert "no tuned table" in features.table_note(env_id)


def test_the_tuning_report_lists_every_grid_a_tuned_gain_comes_from():
    """Each tuned gain of the table lies in a grid the report names (the second-order law's Kp 225 once lay
    outside every grid the report listed: its Kp grid was not printed)."""
    import json

    from ibvs_gym import baselines
    from ibvs_gym.controllers.gains import gain_to_json
    from ibvs_gym.tuning import grid

    report = point_env.tuning_report()
    head = report.split("| tier", 1)[0]
    table = json.loads(baselines.TUNED_PATH.read_text())
    for tier, rows in table["tiers"].items():
        for name, row in rows.items():
            choices = [gain_to_json(g) for g in grid(baselines.BASELINES[name])]
            assert row["gain"] in choices, (tier, name, row["gain"])
            if not isinstance(row["gain"], dict):
                listed = [str(g) for g in choices]
                assert f"[{', '.join(listed)}]" in head, (name, listed)


def _curve(points: list[tuple[int, float, float]]) -> list[dict[str, str]]:
    return [{"timesteps": str(s), "wall_s": str(w), "success": str(p)} for s, w, p in points]


def test_the_fast_config_verdict_rests_on_each_seeds_first_row_at_the_target():
    from ibvs_gym.benchmark.learning import fast_verdict

    quick = _curve([(100, 10.0, 0.2), (200, 20.0, 0.96), (300, 30.0, 1.0)])
    slow = _curve([(100, 30.0, 0.5), (200, 61.0, 0.95)])
    never = _curve([(100, 10.0, 0.5), (200, 20.0, 0.94)])
    met = fast_verdict([(1, quick), (0, quick)])
    assert "**met** (slowest 20 s)" in met
    assert met.index("| 0 ") < met.index("| 1 ")  # rows by seed
    assert "| 200 " in met and "| 96.0 " in met  # the first row at >= 95 %, not the best one
    assert "**not met** (slowest 61 s)" in fast_verdict([(0, quick), (1, slow)])
    lost = fast_verdict([(0, quick), (1, never)])
    assert "**not met**" in lost and "not reached" in lost and "| 94.0 " in lost


def test_the_learning_part_reports_the_shipped_fast_runs_against_wall_time(tmp_path):
    from ibvs_gym.benchmark.learning import FAST_FOLDER, learning_part
    from ibvs_gym.rl.shipped import read_manifest

    report = learning_part(ROOT / "checkpoints" / "PointServo-v0", tmp_path)
    fast = read_manifest(ROOT / "checkpoints" / "PointServo-v0" / FAST_FOLDER)
    assert sorted(e["seed"] for e in fast) == [0, 1, 2, 3, 4]
    assert all(e["config"] == "configs/ppo_fast.yaml" for e in fast)
    assert "| PPO fast config " in report and "Target: every run at >= 95 %" in report
    for name in ("learning_curve.png", "learning_curve_wall.png"):
        assert (tmp_path / "env" / "plots" / name).stat().st_size > 10_000


def test_make_tune_features_tunes_every_env_of_the_features_part():
    from ibvs_gym.benchmark.features import FEATURE_ENVS

    line = next(x for x in (ROOT / "Makefile").read_text().splitlines() if x.startswith("FEATURE_ENVS ="))
    assert sorted(f"ibvs_gym/{e}" for e in line.split("=", 1)[1].split()) == sorted(FEATURE_ENVS)


def test_a_tuned_table_is_stale_only_when_a_source_it_loaded_changed(tmp_path, monkeypatch):
    """A table that lists its sources (``depends_on``) is judged on them alone. At the parent P of the last
    commit that changed ibvs_gym/tuning.py, TUNING_INPUTS has changed since (stale without the list) while
    a source untouched since P leaves a table that lists only it fresh; at the first commit it is stale."""
    from ibvs_gym import baselines
    from ibvs_gym._io import changed_since

    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout

    last = git("log", "-1", "--format=%H", "--", "ibvs_gym/tuning.py").strip()
    parent = git("rev-parse", "--short=12", f"{last}^").strip()
    first = git("rev-list", "--max-parents=0", "HEAD").split()[0][:12]
    untouched = next(
        f"ibvs_gym/features/{p.name}"
        for p in sorted((ROOT / "ibvs_gym" / "features").glob("*.py"))
        if changed_since(parent, (f"ibvs_gym/features/{p.name}",)) == []
        and changed_since(first, (f"ibvs_gym/features/{p.name}",))
    )
    monkeypatch.setattr(baselines, "TUNED_PATH", tmp_path / "tuned_baselines.json")
    env_id = "ibvs_gym/LineServo-v0"
    path = baselines.tuned_path(env_id, "features")
    for commit, deps, stale in ((parent, [untouched], False), (parent, None, True), (first, [untouched], True)):
        table = {"commit": commit, "command": "c", "episodes": 10, "seed": 0, "tiers": {}}
        path.write_text(json.dumps(table if deps is None else {**table, "depends_on": deps}))
        baselines._tuned_table.cache_clear()
        assert ("**stale**" in features.table_note(env_id)) is stale, (commit, deps)
    baselines._tuned_table.cache_clear()


def test_tune_baselines_records_the_sources_its_run_loaded(tmp_path):
    """In a fresh process: the line env's and the tuning's own sources are listed, the arm's plant (which no
    feature env loads) is not; every listed file exists."""
    script = (
        "import sys, runpy; from pathlib import Path; import ibvs_gym.baselines as b; "
        f"b.TUNED_PATH = Path({str(tmp_path / 'tuned_baselines.json')!r}); "
        "sys.argv = ['tune_baselines.py', '--part', 'features', '--env', 'ibvs_gym/LineServo-v0', "
        "'--tiers', 'nominal', '--baselines', 'line IBVS current', '--episodes', '10']; "
        "runpy.run_path('agents/tune_baselines.py', run_name='__main__')"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    table = json.loads((tmp_path / "tuned_baselines_LineServo-v0.json").read_text())
    deps = table["depends_on"]
    assert deps == sorted(deps) and all((ROOT / d).is_file() for d in deps)
    assert {"ibvs_gym/envs/line_servo.py", "ibvs_gym/tuning.py", "ibvs_gym/features/lines.py"} <= set(deps)
    assert "ibvs_gym/arm/plant.py" not in deps


@pytest.mark.parametrize(
    ("flags", "expected"),
    [([], False), (["--untuned"], True), (["--parts", "all"], True)],
    ids=["default", "flag", "all"],
)
def test_the_default_suite_shows_the_tuned_baselines_and_the_full_one_adds_the_registry_gains(
    tmp_path, monkeypatch, flags, expected
):
    """What the CLI asks of the env part: the tuned rows alone by default, the untuned ones too with --untuned
    or in the full suite (``--parts all``; its other parts are stubbed here)."""
    asked = []

    def spy(*args, **kwargs):
        asked.append(args[7])
        return "# env\n", []

    monkeypatch.setattr(cli, "env_part", spy)
    for name in ("analytic", "robustness", "arm", "features", "assumptions", "contact"):
        monkeypatch.setattr(cli, f"{name}_part", _fake_part(name))
    monkeypatch.setattr(cli, "assumptions_part", lambda *a, **k: ("# assumptions\n", "summary"))
    monkeypatch.setattr(cli, "learning_part", lambda *a, **k: "# learning\n")
    argv = ["--parts", "env", "--no-learned", *flags, "--episodes", "2", "--out", str(tmp_path / "results")]
    assert cli.main(argv) == 0
    assert asked == [expected]


def test_the_env_part_without_untuned_rows_has_the_tuned_ones_and_says_so(tmp_path):
    """``untuned=False``: every analytic row is a tuned one or the zero action, and the report says where the
    registry gains are; the default (True) has both."""
    report, _ = point_env.env_part(2, 0, tmp_path, {}, tiers=["nominal"], goal_episodes=2, untuned=False)
    labels = [line.split("|")[2].strip() for line in report.splitlines() if line.startswith("| nominal ")]
    assert labels and all(lbl.endswith("(tuned)") or lbl == "zero action" for lbl in labels)
    assert "IBVS current (tuned)" in labels and "`--untuned` adds them" in report
    report, _ = point_env.env_part(2, 0, tmp_path / "both", {}, tiers=["nominal"], goal_episodes=2)
    both = [line.split("|")[2].strip() for line in report.splitlines() if line.startswith("| nominal ")]
    assert "IBVS current (untuned)" in both and set(labels) < set(both)


def test_the_budget_rule_is_checked_on_every_assumption_learner():
    """The shipped assumption learners keep the rule (5 seeds of 2 M env-steps, at most one rollout more); a
    learner with a seed short, or one that trained longer, does not, and the verdict says so."""
    from ibvs_gym.benchmark.learning import ASSUMPTION_FOLDER, budget_check
    from ibvs_gym.rl.shipped import read_manifest

    entries = read_manifest(ROOT / "checkpoints" / "PointServo-v0" / ASSUMPTION_FOLDER)
    assert "**met**" in budget_check(entries)
    algo = entries[0]["algo"]
    short = [e for e in entries if not (e["algo"] == algo and e["seed"] == entries[0]["seed"])]
    assert "**not met**" in budget_check(short)
    longer = [{**e, "timesteps": 2_100_000} if e is entries[0] else e for e in entries]
    text = budget_check(longer)
    assert "**not met**" in text and "2,015,232 - 2,100,000" in text
    # the keypoint learners' own rule: 5 seeds of 100 k env-steps (their folder beside PointServo-v0's)
    from ibvs_gym.benchmark.learning import KEYPOINT_BUDGET_STEPS

    kp = [{"algo": "dagger_keypoints", "seed": k, "timesteps": 100_016, "wall_s": 600.0} for k in range(5)]
    assert "**met**" in budget_check(kp, KEYPOINT_BUDGET_STEPS, "The keypoint learners")
    assert "**not met**" in budget_check(kp[:4], KEYPOINT_BUDGET_STEPS) and "**not met**" in budget_check(kp)


def test_every_policy_keeps_one_colour_in_every_plot(tmp_path):
    """report.colour: the benchmark's policies get distinct colours, in its fixed order, and a policy keeps
    its colour from plot to plot (its tuning note aside); the plots draw each policy's line in it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.axes
    import numpy as np

    from ibvs_gym import report

    names = cli.policy_names()
    report.colour_order(names)
    colours = [report.colour(n) for n in names]
    assert len(set(colours)) == len(names)  # no two of them alike
    assert (
        report.colour("IBVS mean (tuned on noisy)") == report.colour("IBVS mean (tuned)") == report.colour("IBVS mean")
    )
    assert report.colour("IBVS mean (untuned)") != report.colour("IBVS mean")
    drawn = {}
    original = matplotlib.axes.Axes.step

    def step(self, *args, **kwargs):
        drawn[kwargs["label"]] = kwargs["color"]
        return original(self, *args, **kwargs)

    matplotlib.axes.Axes.step = step
    try:
        for order in (["PPO", "IBVS mean (tuned)"], ["IBVS mean (tuned on noisy)", "PPO"]):
            curves = {n: np.linspace(0, 1, 5) for n in order}
            report.time_to_success_curves(curves, "nominal", tmp_path / f"{order[0]}.png")
            assert drawn[order[0]] == report.colour(order[0]) and drawn[order[1]] == report.colour(order[1])
    finally:
        matplotlib.axes.Axes.step = original


def test_the_assumptions_part_gets_the_separating_tiers_learners_zero_shot(tmp_path, monkeypatch):
    """The command line hands the assumptions part the shipped algorithms trained on a separating tier
    (zero-shot) and those of the assumptions folder, not those trained on nominal alone."""
    got = {}

    def part(episodes, seed, stage, learned, *args):
        got.update(learned)
        return "# assumptions\n", "# summary\n"

    monkeypatch.setattr(cli, "assumptions_part", part)
    monkeypatch.setattr(cli, "load_learned", lambda folder, n=None: {"A": [], "B": []} if folder.name != "assumptions"
                        else {"C": []})  # fmt: skip
    tiers = {"A": {"nominal"}, "B": {"nominal", "flip_noisy"}, "C": {"tracking_noisy"}}
    monkeypatch.setattr(cli, "trained_tiers", lambda folder: tiers if folder is not None else {})
    assert cli.main(["--parts", "assumptions", "--out", str(tmp_path / "results")]) == 0
    assert sorted(got) == ["B", "C"]


def test_readme_runs_copy_their_plots_into_the_docs_and_list_them_relative_to_each_page(tmp_path):
    """cli.update_plots: the plots of the parts that ran replace their docs folder whole (a plot the run no
    longer draws goes), each plot block lists its own files linked from its page (a page in a subfolder
    too), and a part that did not run keeps its plots and its block."""
    repo, out = tmp_path / "repo", tmp_path / "results"
    (repo / "docs" / "sub").mkdir(parents=True)
    readme = repo / "README.md"
    readme.write_text("# readme\n")
    block = "<!-- benchmark:plots:{0} -->\nold\n<!-- /benchmark:plots:{0} -->\n"
    (repo / "docs" / "a.md").write_text("# a\n\n" + block.format("env") + block.format("robustness"))
    (repo / "docs" / "sub" / "b.md").write_text("# b\n\n" + block.format("learning"))
    for part, names in {"env": ["success_vs_rotation", "learning_curve"], "robustness": ["pixel_noise"]}.items():
        (out / part / "plots").mkdir(parents=True)
        for n in names:
            (out / part / "plots" / f"{n}.png").write_bytes(f"png {part} {n}".encode())
    stale = repo / "docs" / "plots" / "env" / "camera_paths_nominal.png"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"an earlier run's")
    kept = repo / "docs" / "plots" / "robustness" / "depth_bias.png"
    kept.parent.mkdir(parents=True)
    kept.write_bytes(b"kept")

    cli.update_plots(readme, out, ["env"])
    docs = repo / "docs" / "plots"
    assert sorted(p.name for p in (docs / "env").iterdir()) == ["learning_curve.png", "success_vs_rotation.png"]
    assert (docs / "env" / "learning_curve.png").read_bytes() == b"png env learning_curve"
    a, b = (repo / "docs" / "a.md").read_text(), (repo / "docs" / "sub" / "b.md").read_text()
    assert "![success vs rotation](plots/env/success_vs_rotation.png)\n<!-- /benchmark:plots:env -->" in a
    assert "learning_curve" not in a and "<!-- benchmark:plots:robustness -->\nold\n" in a  # not run: kept
    assert "<!-- benchmark:plots:learning -->\n![learning curve](../plots/env/learning_curve.png)\n<!--" in b
    assert kept.read_bytes() == b"kept" and not list(docs.glob(".*"))  # no staging folder left
    cli.update_plots(readme, out, ["robustness"])
    assert [p.name for p in (docs / "robustness").iterdir()] == ["pixel_noise.png"]
    assert "![pixel noise](plots/robustness/pixel_noise.png)" in (repo / "docs" / "a.md").read_text()


def _shipped(name):
    return str(ROOT / "checkpoints" / "PointServo-v0" / f"{name}.safetensors")


def test_your_policy_joins_the_learned_ones_of_every_part_that_evaluates_them(tmp_path, monkeypatch):
    """--policy NAME=PATH: the policy ``ibvs_gym.load_policy`` gives for PATH, as a learned algorithm of one
    seed beside the shipped ones in the env, robustness and assumptions parts (zero-shot there, whatever
    it trained on); with --no-learned, beside the analytic policies alone."""
    import numpy as np

    import ibvs_gym

    got = {}

    def spy(part):
        def run(*args, **kwargs):
            got[part] = args[3]
            return ("# x\n", []) if part == "env" else ("# x\n", "# s\n") if part == "assumptions" else "# x\n"

        return run

    for part in ("env", "robustness", "assumptions"):
        monkeypatch.setattr(cli, f"{part}_part", spy(part))
    monkeypatch.setattr(cli, "summary_report", lambda *a: "# brief\n")
    monkeypatch.setattr(cli, "learning_part", lambda *a, **k: "# learning\n")
    out = tmp_path / "results"
    argv = ["--parts", "env,robustness,assumptions", "--workers", "1", "--out", str(out)]
    assert cli.main([*argv, "--policy", f"mine={_shipped('ppo_seed3')}"]) == 0
    obs = np.random.default_rng(0).normal(size=(5, 34)).astype(np.float32)
    expected = ibvs_gym.load_policy(_shipped("ppo_seed3")).predict(obs, deterministic=True)[0]
    for part in ("env", "robustness", "assumptions"):
        assert "mine" in got[part] and len(got[part]["mine"]) == 1, part
        np.testing.assert_array_equal(got[part]["mine"][0][1].predict(obs, deterministic=True)[0], expected)
    assert "PPO" in got["env"]  # beside the shipped ones
    got.clear()
    assert cli.main([*argv, "--no-learned", "--policy", _shipped("ppo_seed3")]) == 0
    assert list(got["env"]) == ["ppo_seed3"]  # the file's name when no NAME is given


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("PPO={}", "--policy: the name 'PPO' is taken"),
        ("IBVS mean={}", "--policy: the name 'IBVS mean' is taken"),
        ("={}", "is not \\[NAME=\\]PATH"),
        ("x=nowhere/ppo.safetensors", "nowhere/ppo.safetensors"),
        (f"arm={ROOT / 'checkpoints' / 'ArmServo-v0' / 'ppo_seed0.safetensors'}", "trained on ibvs_gym/ArmServo-v0"),
    ],
)
def test_a_policy_the_benchmark_cannot_evaluate_is_refused_naming_it(tmp_path, capsys, spec, message):
    with pytest.raises(SystemExit):
        cli.main(["--parts", "env", "--out", str(tmp_path / "r"), "--policy", spec.format(_shipped("ppo_seed0"))])
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "r").exists()  # refused before anything ran


def test_a_checkpoints_folder_without_a_manifest_is_refused_naming_it(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["--parts", "env", "--out", str(tmp_path / "r"), "--checkpoints", str(tmp_path)])
    assert f"--checkpoints: {tmp_path} has no manifest.json" in capsys.readouterr().err


def test_your_policy_runs_the_benchmarks_own_episodes(tmp_path):
    """Its rows of env/episodes.csv are the episodes ``evaluation.evaluate`` runs on the benchmark's test
    seeds (1 000 000 + i) for the policy loaded from the path: the same starts as every baseline's."""
    from ibvs_gym import load_policy
    from ibvs_gym.evaluation import evaluate

    out = tmp_path / "results"
    argv = ["--parts", "env", "--tiers", "nominal", "--episodes", "4", "--goal-episodes", "4", "--workers", "1"]
    assert cli.main([*argv, "--no-learned", "--out", str(out), "--policy", f"mine={_shipped('ppo_seed1')}"]) == 0
    import csv

    records = list(csv.DictReader((out / "env" / "episodes.csv").read_text().splitlines()))
    rows = [r for r in records if r["policy"] == "mine seed 0"]
    mine = evaluate(load_policy(_shipped("ppo_seed1")), "x", "nominal", 4, 1_000_000)
    assert [(int(r["seed"]), int(r["steps"]), r["outcome"]) for r in rows] == [
        (1_000_000 + i, e.steps, e.outcome) for i, e in enumerate(mine)
    ]
    # the network's float32 sums differ in the last bits with the batch's size (the benchmark's batch holds more)
    assert [float(r["final_pixel_error"]) for r in rows] == pytest.approx([e.final_pixel_error for e in mine], rel=1e-4)
    baseline = [r for r in records if r["policy"] == "IBVS mean (tuned)"]
    assert [r["seed"] for r in baseline] == [r["seed"] for r in rows]


def test_a_policy_keeps_its_line_whatever_its_label_says_and_learned_lines_are_dashed():
    """report.style: "PPO seed 0" (the robustness curves) and "PPO" (the env part's pooled seeds) are one
    line; a learned policy's is dashed, an analytic one's solid; IBVS current and PPO, of like blues
    (tab20's and Set1's), differ in their markers."""
    from ibvs_gym import report

    report.colour_order(cli.policy_names(), learned=cli.learned_names())
    assert report.style("PPO seed 0") == report.style("PPO") and report.style("PPO")["linestyle"] == "--"
    assert report.style("IBVS current (tuned on noisy)") == report.style("IBVS current")
    assert report.style("IBVS current")["linestyle"] == "-"
    assert report.style("IBVS current")["marker"] != report.style("PPO")["marker"]
    assert report.style("Residual PPO seed 12")["color"] == report.colour("Residual PPO")


def _drawn(monkeypatch, method):
    """Every call of matplotlib's Axes.``method`` while a plot draws: (x, y, kwargs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.axes

    calls = []
    original = getattr(matplotlib.axes.Axes, method)

    def spy(self, x, y, *args, **kwargs):
        calls.append((np.asarray(x, dtype=float), np.asarray(y, dtype=float), kwargs))
        return original(self, x, y, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, method, spy)
    return calls


def test_policies_at_the_same_success_stay_visible_side_by_side(tmp_path, monkeypatch):
    """success_vs_rotation: three policies that all solve every episode are drawn shifted sideways from
    the bin centres, by a third of a bin at most between the outermost, in the order they come."""
    from ibvs_gym import report
    from ibvs_gym.evaluation import Episode

    fields = {f: 0.0 for f in Episode.__dataclass_fields__}
    solved = {"tier": "nominal", "success": True, "final_pixel_error": 1.0, "outcome": "success", "steps": 10}
    records = [
        Episode(**{**fields, **solved, "policy": p, "initial_rotation_deg": rot})
        for p in ("a", "b", "c")
        for rot in (5.0, 20.0)
    ]
    calls = _drawn(monkeypatch, "plot")
    report.success_vs_rotation(records, ["a", "b", "c"], tmp_path / "r.png", bin_deg=15.0, tiers="nominal")
    xs = [x for x, y, _ in calls if np.nanmax(y) == 100.0]
    assert len(xs) == 3
    centres = np.arange(7.5, 180.0, 15.0)
    np.testing.assert_allclose(xs[0] - centres, -2.5) and np.testing.assert_allclose(xs[1], centres)
    np.testing.assert_allclose(xs[2] - centres, 2.5)


def test_time_to_success_shows_the_steps_where_episodes_are_solved(tmp_path, monkeypatch):
    """The axis ends a little after the last episode solved (15 % on, at least 10 steps), and spans the
    whole episode when none is."""
    import matplotlib.pyplot as plt

    from ibvs_gym import report

    limits = []
    monkeypatch.setattr(report, "_save", lambda fig, path: (limits.append(fig.axes[0].get_xlim()), plt.close(fig)))
    solved = np.r_[np.zeros(20), np.linspace(0.1, 1.0, 21), np.ones(210)]  # the last rise at step 40
    report.time_to_success_curves({"a": solved, "b": np.zeros(251)}, "nominal", tmp_path / "t.png")
    report.time_to_success_curves({"a": np.zeros(251)}, "nominal", tmp_path / "u.png")
    assert limits == [(0.0, 47.0), (0.0, 250.0)]


def test_the_rotation_plot_takes_the_noisy_tier_when_its_noise_free_one_did_not_run():
    assert point_env.rotation_tiers(["nominal", "large_rotation_noisy", "flip_noisy"]) == [
        "nominal",
        "large_rotation_noisy",
    ]
    assert point_env.rotation_tiers(list(point_env.TIERS)) == ["nominal", "large_rotation"]
    assert point_env.rotation_tiers(["flip_noisy"]) == []


def test_the_readme_shows_the_features_parts_learned_against_best_section():
    from ibvs_gym.benchmark.cli import features_versus

    report = (
        "# The other visual features\n\nrows\n\n## Learned against the best tuned baseline\n\n| a |\n\n"
        "## Reference cases\n\nx"
    )
    out = features_versus(report)
    assert out.startswith("# Learned against the best tuned law") and "| a |" in out and "Reference" not in out
    from ibvs_gym._io import git_commit

    assert f"at commit {git_commit()}" in out  # the README's block names the commit it came from
    assert features_versus("# The other visual features\n\nrows\n\n## Reference cases\n\nx") == ""
    readme = (ROOT / "README.md").read_text()
    assert "<!-- benchmark:features_summary -->" in readme and "<!-- /benchmark:features_summary -->" in readme
