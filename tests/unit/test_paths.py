"""Where the repository is, and which revision of it made a report's figures."""
from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from clseg_core.common.paths import run_revision, source_revision

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


@pytest.fixture
def checkout(tmp_path: Path) -> tuple[Path, Callable[..., str]]:
    """A git checkout with one commit of a.py (x = 1), and a git runner in it."""
    repo = tmp_path / "checkout"
    repo.mkdir()

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@example.com", *args],
                              capture_output=True, text=True, check=True).stdout.strip()

    git("init", "-q")
    (repo / "a.py").write_text("x = 1\n")
    git("add", "a.py")
    git("commit", "-q", "-m", "one")
    return repo, git


@needs_git
def test_source_revision_names_the_commit_and_says_when_tracked_files_changed(checkout, tmp_path):
    repo, git = checkout
    commit = git("rev-parse", "--short", "HEAD")
    assert source_revision(repo) == commit
    (repo / "notes.txt").write_text("untracked files do not count\n")
    assert source_revision(repo) == commit
    (repo / "a.py").write_text("x = 2\n")
    assert source_revision(repo) == commit + "+changes"
    plain = tmp_path / "not_a_checkout"
    plain.mkdir()
    assert source_revision(plain) is None


@needs_git
def test_a_report_names_the_commit_its_run_began_at_and_says_when_the_checkout_moved(checkout):
    """A long evaluation runs the code of the checkout as it was when the run began: a commit made
    meanwhile did not make its figures (this happened: a demo reported the commit made during it)."""
    repo, git = checkout
    first = source_revision(repo)
    assert run_revision(first, repo) == first
    (repo / "a.py").write_text("x = 2\n")
    git("commit", "-q", "-am", "two")
    second = git("rev-parse", "--short", "HEAD")
    assert run_revision(first, repo) == f"{first} (checkout at {second} when the run ended)"
