"""The docs keep their promises: every recorded benchmark result is cited, the README stays a user's page, and the
links between the docs resolve."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "plugins").glob("*/README.md"))]


def _citation_patterns() -> list[re.Pattern[str]]:
    """Result-file names the docs cite, with their shorthands: ``{a,b}`` alternatives, ``<recipe>`` and ``*`` for
    any name part, ``[-second]`` for an optional part."""
    text = "\n".join(p.read_text(encoding="utf-8") for p in DOCS)
    text = re.sub(r"\{[^{}]*\}", lambda m: re.sub(r"\s+", "", m.group(0)), text)  # alternatives across a line break

    def expand(token: str) -> list[str]:
        match = re.search(r"\{([^{}]*)\}", token)
        if not match:
            return [token]
        alternatives = match.group(1).split(",")
        return [t for alt in alternatives for t in expand(token[: match.start()] + alt + token[match.end() :])]

    patterns = []
    for token in set(re.findall(r"[A-Za-z0-9_.{}<>\[\]*,-]+\.(?:json|md|png)\b", text)):
        for name in expand(token):
            regex = re.escape(re.sub(r"<[^>]*>", "@", name).replace("*", "@")).replace("@", "[A-Za-z0-9_.-]*")
            regex = re.sub(r"\\\[([^\]]*)\\\]", lambda m: "(?:" + m.group(1).replace("\\-", "-") + ")?", regex)
            patterns.append(re.compile(regex))
    return patterns


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs the git checkout")
def test_every_recorded_result_is_cited_by_the_docs() -> None:
    tracked = subprocess.run(
        ["git", "ls-files", "benchmarks/results"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    assert tracked, "no recorded results found"
    patterns = _citation_patterns()
    uncited = [f for f in tracked if not any(p.fullmatch(Path(f).name) for p in patterns)]
    assert not uncited, f"results no doc cites (cite them or remove them): {uncited}"


def test_the_readme_is_a_users_page() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.encode()) < 12_000
    for section in ("## Install, test, run", "## Commands", "## Recipes", "Adding a decoder", "Adding an env"):
        assert section in text
    assert "Adding a method" in text and "## Serving a policy to a robot" in text and "docs/results.md" in text


def test_links_between_the_docs_resolve() -> None:
    broken = []
    for doc in DOCS:
        for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", doc.read_text(encoding="utf-8")):
            if "://" not in target and not (doc.parent / target).exists():
                broken.append(f"{doc.relative_to(ROOT)} -> {target}")
    assert not broken, broken


def test_the_changelog_lists_changes_not_scores() -> None:
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert "## [Unreleased]" in text
    scores = re.findall(r"\d+(?:\.\d+)?% ", text)
    assert not scores, f"the CHANGELOG carries scores (they belong in docs/results.md): {scores[:5]}"
