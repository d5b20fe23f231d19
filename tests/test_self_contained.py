"""The repository stands alone (issue 9, item 7): nothing in its code, tests, docs or configuration
reaches outside it. A clone with nothing beside it passes its own tests; CI runs from a clean clone."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

# Every test here starts a process (issue 24: crossing a process boundary makes a test sitl).
pytestmark = pytest.mark.sitl


REPO = Path(__file__).resolve().parents[1]
# A path that leaves the repository: the workspace's shared folder, or an absolute path into the
# machine this was written on.
OUTSIDE = re.compile(r"\.\./shared|/work/(main|shared)\b|\.\./\.\./")


def _tracked_text_files() -> list[Path]:
    try:
        listed = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = []
    for name in listed.splitlines():
        path = REPO / name
        if path.suffix in {".py", ".md", ".toml", ".yml", ".yaml", ".txt", ".cfg", ".json", ".proto", ".xml", ""} \
                and path.is_file() and "generated" not in path.parts:
            files.append(path)
    return files


def test_no_file_reaches_outside_the_repository() -> None:
    this = Path(__file__).resolve()
    found = []
    for path in _tracked_text_files():
        if path.resolve() == this:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                found.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:100]}")
    assert not found, "references outside the repository:\n" + "\n".join(found)


# A cited document: a file name ending in .md, optionally with a path (``docs/sitl-contracts.md``,
# ``control-design.md``, ``docs/spec/vfa-model.md``), not part of a URL.
CITED_DOC = re.compile(r"(?<![\w/:.-])((?:[\w.-]+/)*[\w.-]+\.md)\b")


#: Documents the tools write (not citations): ``vfa-sitl regress`` writes ``OUT/report.md`` (sitl/regress/report.py).
WRITTEN_DOCUMENTS = frozenset({"report.md"})


def test_every_cited_document_is_in_the_repository() -> None:
    """Citations such as "control-design.md, Gain scheduling" or "docs/sitl-processes.md" resolve
    in a clone: the path exists from the repository's root, or (a bare name) one tracked document
    has that name. The specifications are in docs/spec/."""
    files = _tracked_text_files()
    documents = {path.name for path in files if path.suffix == ".md"}
    missing = []
    for path in files:
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            for cited in CITED_DOC.findall(line):
                if cited.rsplit("/", 1)[-1] in WRITTEN_DOCUMENTS:
                    continue
                if "/" in cited:
                    if not ((REPO / cited).is_file() or (path.parent / cited).is_file()):
                        missing.append(f"{path.relative_to(REPO)}:{number}: {cited}")
                elif cited not in documents:
                    missing.append(f"{path.relative_to(REPO)}:{number}: {cited}")
    assert not missing, "documents cited but not in the repository:\n" + "\n".join(missing)
