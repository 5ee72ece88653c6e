"""The documentation stays a user's guide and the code comments say why, not what happened.

The README is what a user reads first: it stays short (design notes live in docs/), and
every file, folder or image it points to exists. docs/ and benchmarks/RESULTS.md are held to
their links too. Commit hashes, run numbers and the story of what was tried belong in
benchmarks/RESULTS.md, never in code comments or docstrings, where they go stale the moment
the code changes.
"""
from __future__ import annotations

import ast
import io
import re
import subprocess
import tokenize
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
README_MAX_LINES = 320
DOCS = sorted((REPO / "docs").glob("*.md"))
RESULTS = REPO / "benchmarks" / "RESULTS.md"
LINKED_DOCUMENTS = [README, *DOCS, RESULTS]

#: a markdown link or image: [text](target) or ![alt](target)
MARKDOWN_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
#: a path in backticks that names a file of this repository: a top-level folder, then a file
#: with an extension (`tools/demo.sh`, `kernels/cl/render.cl`); placeholders (<name>) excluded
BACKTICK_PATH = re.compile(r"`((?:\.ci|benchmarks|docs|farm|kernels|operators|panels|readers|"
                           r"render_engine|tests|tools)/[\w./-]*[\w-]\.?[\w]*)`")
#: what a commit hash looks like: 7-40 hex digits with at least one digit and one letter
COMMIT_HASH = re.compile(r"\b(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b")
RUN_NUMBER = re.compile(r"\bruns? \d+(?:-\d+)?\b", re.IGNORECASE)
TRIED = re.compile(r"\b(tried and not kept|not kept)\b", re.IGNORECASE)

#: files whose comments may name a commit, and why
HASH_ALLOWED = {
    # the recipe that rebuilds a binary fixture saved by an old add-on version: it needs the
    # commit to check out
    "tests/blender/fixtures/make_pre_rename_blend.py",
}


def _source_files(*suffixes) -> list[str]:
    """The repository's files with these suffixes: git's list (tracked and not ignored), or,
    outside a git checkout, every file except virtual environments and build outputs."""
    try:
        listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                                cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        skip = re.compile(r"^(\.venv|build/|dist/|wheels/|benchmarks/out/)|__pycache__")
        listed = [p.relative_to(REPO).as_posix() for p in REPO.rglob("*")]
        listed = [f for f in listed if not skip.search(f)]
    return sorted(f for f in listed if f.endswith(suffixes) and (REPO / f).is_file())


def python_comments(text: str) -> list[tuple[int, str]]:
    """(line, text) of every # comment and every docstring line of a Python source."""
    found = [(tok.start[0], tok.string) for tok in tokenize.generate_tokens(io.StringIO(text).readline)
             if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    and isinstance(first.value.value, str)):
                found += [(first.lineno + i, line) for i, line in enumerate(first.value.value.splitlines())]
    return found


def opencl_comments(text: str) -> list[tuple[int, str]]:
    """(line, text) of every line of every // and /* */ comment of an OpenCL C source."""
    found = []
    for m in re.finditer(r"//[^\n]*|/\*.*?\*/", text, re.S):
        first = text.count("\n", 0, m.start()) + 1
        found += [(first + i, line) for i, line in enumerate(m.group().splitlines())]
    return found


def history_in_comments(path: str, text: str) -> list[str]:
    comments = python_comments(text) if path.endswith(".py") else opencl_comments(text)
    problems = []
    for line, comment in comments:
        for pattern, what in ((COMMIT_HASH, "a commit hash"), (RUN_NUMBER, "a run number"),
                              (TRIED, "what was tried")):
            if pattern is COMMIT_HASH and path in HASH_ALLOWED:
                continue
            m = pattern.search(comment)
            if m:
                problems.append(f"{path}:{line}: {what} ({m.group()!r}) in a comment: {comment.strip()}")
    return problems


def test_readme_is_a_users_guide_of_at_most_about_300_lines():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, (
        f"README.md has {lines} lines (at most {README_MAX_LINES}): move design notes to docs/ "
        "and run logs to benchmarks/RESULTS.md")
    for section in ("## The two commands", "## Benchmarks", "## Limitations"):
        assert f"\n{section}\n" in README.read_text(encoding="utf-8"), f"README.md lacks {section!r}"


def test_readme_names_the_two_commands_and_both_exist():
    text = README.read_text(encoding="utf-8")
    for command in ("bash tools/demo.sh", "bash tools/test.sh"):
        assert command in text, f"README.md no longer names {command!r}"
        assert (REPO / command.split()[1]).is_file()


@pytest.mark.parametrize("document", LINKED_DOCUMENTS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_file_a_document_names_exists(document):
    text = document.read_text(encoding="utf-8")
    missing = []
    for target in MARKDOWN_LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue                                   # a web address or an anchor
        if not (document.parent / target.split("#")[0]).exists():
            missing.append(f"link {target}")
    # RESULTS.md is history: the files its old runs name (outputs, retired scripts) may be gone
    for path in [] if document == RESULTS else BACKTICK_PATH.findall(text):
        if "." in Path(path).name and not (REPO / path).exists():
            missing.append(f"`{path}`")
    assert not missing, f"{document.relative_to(REPO)} names files that do not exist: {missing}"


def test_the_readme_links_every_document_and_its_images():
    text = README.read_text(encoding="utf-8")
    links = set(MARKDOWN_LINK.findall(text))
    for doc in DOCS:
        assert f"docs/{doc.name}" in links, f"README.md does not link docs/{doc.name}"
    images = [t for t in links if t.endswith(".png")]
    assert "docs/first_render.png" in images and "benchmarks/clean_obstacle.png" in images


def test_no_commit_hashes_or_run_numbers_in_code_comments():
    problems = []
    for path in _source_files(".py", ".cl"):
        problems += history_in_comments(path, (REPO / path).read_text(encoding="utf-8"))
    assert not problems, "history belongs in benchmarks/RESULTS.md:\n" + "\n".join(problems)


def test_the_comment_check_finds_each_kind_of_history():
    python = ('"""Docstring at 1a2b3c4d."""\nx = 1  # see run 53\n'
              'def f():\n    """Tried and not kept: a loop."""\n')
    opencl = "int x; /* measured\n * on 840f11f */ int y; // runs 48-52\n"
    assert len(history_in_comments("m.py", python)) == 3
    assert len(history_in_comments("k.cl", opencl)) == 2
    clean = '"""Deterministic: 0x7f800000 and 1.0000001 are no hashes; PoCL runs 3D ranges."""\n'
    assert history_in_comments("m.py", clean) == []
