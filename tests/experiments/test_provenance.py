"""Tests for jamrl.experiments.provenance: the build behind a result, and what makes it stale."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from jamrl.experiments import provenance
from jamrl.experiments.provenance import COMMIT, NUMBER_PACKAGES, build, changes, describe


def test_the_build_names_every_package_that_can_change_a_number() -> None:
    made = build()
    assert set(NUMBER_PACKAGES) <= set(made)
    assert made["numpy"] != provenance.ABSENT and made["gymnasium"] != provenance.ABSENT


def test_versions_make_an_episode_stale_the_commit_does_not() -> None:
    now = {"numpy": "2.1.0", "torch": "2.5", COMMIT: "b" * 40}
    assert changes({"numpy": "2.1.0", "torch": "2.5", COMMIT: "a" * 40}, now) == []
    assert changes({"numpy": "1.26.4", "torch": "2.5"}, now) == ["numpy 1.26.4 (now 2.1.0)"]
    assert changes({"numpy": "2.1.0"}, now) == ["torch absent (now 2.5)"]
    assert changes(None, now) == ["no recorded versions"]


def test_describe_puts_jamrl_and_its_commit_first() -> None:
    text = describe({"numpy": "2.1.0", "jamrl": "0.1.0", COMMIT: "0123456789abcdef+dirty"})
    assert text == "jamrl 0.1.0 (commit 0123456789ab+dirty), numpy 2.1.0"
    assert describe(None) == "versions not recorded"


def git(folder: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(folder), *args], check=True, capture_output=True)


def test_git_commit_of_a_checkout_clean_and_dirty(tmp_path: Path) -> None:
    package = tmp_path / "src" / "jamrl"
    package.mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    assert provenance.git_commit(package) is None  # not a checkout
    try:
        git(tmp_path, "init", "-q")
        git(tmp_path, "add", ".")
        git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("git is not usable here")
    head = subprocess.run(
        ["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    assert provenance.git_commit(package) == head
    (package / "a.py").write_text("x = 2\n")
    assert provenance.git_commit(package) == head + "+dirty"


def test_the_cpu_is_recorded_but_never_makes_an_episode_stale() -> None:
    info = "processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse4_2 avx avx2\n"
    assert provenance.cpu(info) == "AMD EPYC (avx2)"
    assert provenance.cpu("model name : Some CPU\n") == "Some CPU"
    assert build()[provenance.CPU]  # this machine's
    made = {"numpy": "2.1.0", provenance.CPU: "Intel Xeon (avx512f)"}
    assert changes(made, {"numpy": "2.1.0", provenance.CPU: "AMD EPYC (avx2)"}) == []
    assert describe(made).endswith(", on Intel Xeon (avx512f)")
