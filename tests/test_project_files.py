"""The project's own files agree with each other: licence, citation, version, changelog."""

from pathlib import Path

import tomllib
import yaml

import ibvs_gym

ROOT = Path(__file__).resolve().parent.parent


def test_the_licence_file_is_the_one_the_package_declares():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"]["text"]
    assert declared == "BSD-3-Clause"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License") and "Neither the name of the copyright holder" in text


def test_the_citation_file_is_valid_cff_with_the_packages_version_and_licence():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    for key in ("cff-version", "message", "title", "authors", "version", "license"):
        assert cff.get(key), key
    assert cff["version"] == ibvs_gym.__version__ and cff["license"] == "BSD-3-Clause"
    assert all("name" in a or "family-names" in a for a in cff["authors"])


def test_the_changelog_names_the_version_and_holds_no_measured_number():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert f"({ibvs_gym.__version__})" in text
    import re

    assert not re.search(r"\d+(\.\d+)?\s*(%|s\b|x\b|fps|steps/s)", text), "numbers belong in generated blocks"
