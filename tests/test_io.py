"""Atomic writes keep file modes; paths named by files stay inside their folder."""

import os
import stat

import pytest

from ibvs_gym._io import resolve_inside, write_text


def test_atomic_write_keeps_the_mode_of_the_file_it_replaces(tmp_path):
    path = tmp_path / "README.md"
    path.write_text("old")
    os.chmod(path, 0o644)
    write_text(path, "new")
    assert path.read_text() == "new" and stat.S_IMODE(path.stat().st_mode) == 0o644
    os.chmod(path, 0o640)
    write_text(path, "newer")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_a_new_file_gets_the_umask_default(tmp_path):
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "new.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o644
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_resolve_inside(tmp_path):
    (tmp_path / "a").mkdir()
    assert resolve_inside(tmp_path, "a/b.json", "file") == (tmp_path / "a" / "b.json").resolve()
    for bad in ("../x", "/x", "a/../../x", "", None, 5):
        with pytest.raises(ValueError, match=r"^file"):
            resolve_inside(tmp_path, bad, "file")


def test_a_measuring_script_prints_and_writes_its_block_with_the_commit(tmp_path, capsys):
    """print_and_record: what the body prints reaches stdout and, given a file, replaces its markers' text
    (the README's speed tables), headed by the commit; a file without the markers is refused by name."""
    import pytest

    from ibvs_gym._io import git_commit, print_and_record

    readme = tmp_path / "README.md"
    readme.write_text("before\n<!-- speed:core -->\nold\n<!-- /speed:core -->\nafter\n")
    print_and_record(lambda: print("| a | 1 |"), readme, "speed:core")
    assert capsys.readouterr().out == "| a | 1 |\n"
    text = readme.read_text()
    assert text.startswith("before\n<!-- speed:core -->\n`") and text.endswith("<!-- /speed:core -->\nafter\n")
    assert f"at commit {git_commit()}" in text and "```\n| a | 1 |\n```" in text and "old" not in text
    with pytest.raises(ValueError, match=r"nor the docs pages beside it have <!-- speed:env --> \.\.\."):
        print_and_record(lambda: None, readme, "speed:env")


def test_a_generated_block_is_written_into_every_page_that_holds_it(tmp_path):
    """replace_block: the README and the docs pages beside it (docs/**/*.md), each one holding the markers
    gets the block, the others are left as they were."""
    from ibvs_gym._io import replace_block

    (tmp_path / "docs" / "api").mkdir(parents=True)
    readme, page, other = tmp_path / "README.md", tmp_path / "docs" / "api" / "a.md", tmp_path / "docs" / "b.md"
    readme.write_text("R\n<!-- benchmark:x -->\nold\n<!-- /benchmark:x -->\n")
    page.write_text("P\n<!-- benchmark:x -->\n<!-- /benchmark:x -->\nend\n")
    other.write_text("no markers\n")
    replace_block(readme, "benchmark:x", "new")
    assert readme.read_text() == "R\n<!-- benchmark:x -->\nnew\n<!-- /benchmark:x -->\n"
    assert page.read_text() == "P\n<!-- benchmark:x -->\nnew\n<!-- /benchmark:x -->\nend\n"
    assert other.read_text() == "no markers\n"
    readme.write_text("R\n")
    replace_block(readme, "benchmark:x", "newer")  # the page alone holds it now
    assert "newer" in page.read_text() and readme.read_text() == "R\n"


def test_git_commit_takes_the_value_a_make_recipe_pinned(monkeypatch):
    from ibvs_gym import _io

    _io.git_commit.cache_clear()
    try:
        monkeypatch.setenv("IBVS_GYM_COMMIT", "0123456789ab")
        assert _io.git_commit() == "0123456789ab"
        _io.git_commit.cache_clear()
        monkeypatch.delenv("IBVS_GYM_COMMIT")
        described = _io.git_commit()
        assert described and described != "0123456789ab"  # git describe again
    finally:
        _io.git_commit.cache_clear()
