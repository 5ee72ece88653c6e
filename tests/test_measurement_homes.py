"""Measurement has one home (issue 26, finding 3), read from the sources (nothing runs):

* tests/ and benchmarks/ do not import each other, nor put each other on sys.path or run each
  other's files: what both need lives in kernels/ or tools/;
* the tree has one RMSE: kernels/image_error.py's ``rms_error`` (and ``covered_rmse``, the
  image error built on it); no other module defines an RMSE or computes a root of a mean.
"""
import ast
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIDES = ("tests", "benchmarks")
RMSE_HOME = ROOT / "kernels" / "image_error.py"
# a function named rms, rmse or rms_... / ..._rmse, and the root of a mean written out
RMSE_PATTERNS = (re.compile(r"def\s+(\w+_)?rmse?(_\w+)?\s*\("), re.compile(r"sqrt\(.*mean\("))


def sources(folder: str):
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "out" not in p.relative_to(ROOT).parts)


def modules(folder: str) -> set:
    """The names a file of ``folder`` is imported by (its stem, on sys.path), and the folder's."""
    return {p.stem for p in sources(folder)} | {folder}


def reaches(source: str, names: set, folder: str) -> list:
    """What in ``source`` imports one of ``names``, or joins ``folder`` onto a path (a sys.path
    entry or a script to run), as 'line: what'."""
    found = []
    tree = ast.parse(source)
    # a document under the folder (benchmarks/RESULTS.md, which test_docs checks the links of)
    # is read, not run: folder / "x.md" is no crossing
    documents = {id(node.left) for node in ast.walk(tree)
                 if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div)
                 and isinstance(node.right, ast.Constant) and str(node.right.value).endswith(".md")}
    for node in ast.walk(tree):
        if id(node) in documents:
            continue
        if isinstance(node, ast.Import):
            found += [f"{node.lineno}: import {a.name}" for a in node.names if a.name.split(".")[0] in names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module.split(".")[0] in names:
            found.append(f"{node.lineno}: from {node.module} import")
        elif (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and isinstance(node.right, ast.Constant)
              and node.right.value == folder):
            found.append(f"{node.lineno}: path / {folder!r}")
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "join"
              and any(isinstance(a, ast.Constant) and a.value == folder for a in node.args)):
            found.append(f"{node.lineno}: join(..., {folder!r})")
    return found


def crossings(side: str) -> dict:
    other = SIDES[1 - SIDES.index(side)]
    names = modules(other) - modules(side) | {other}      # a name both sides define is each side's own
    out = {}
    for path in sources(side):
        hits = reaches(path.read_text(), names, other)
        if hits:
            out[str(path.relative_to(ROOT))] = hits
    return out


def test_the_check_sees_imports_path_entries_and_scripts_of_the_other_side():
    names = modules("benchmarks")
    assert {"harness", "scenes", "bench_presets"} <= names
    src = ("import harness\nfrom bench_presets import SCENES\nimport sys\n"
           "sys.path.insert(0, str(ROOT / 'benchmarks'))\nrun(os.path.join(ROOT, 'benchmarks', 'x.py'))\n"
           "import numpy\nfrom kernels.image_error import covered_rmse\nRESULTS = ROOT / 'benchmarks' / 'RESULTS.md'\n")
    lines = sorted(int(h.split(":")[0]) for h in reaches(src, names | {"benchmarks"}, "benchmarks"))
    assert lines == [1, 2, 4, 5]


def test_tests_reach_nothing_of_benchmarks():
    assert crossings("tests") == {}


def test_benchmarks_reach_nothing_of_tests():
    assert crossings("benchmarks") == {}


def error_definitions(text: str) -> list:
    return [f"{k}: {line.strip()}" for k, line in enumerate(text.splitlines(), 1)
            if any(p.search(line) for p in RMSE_PATTERNS)]


def test_the_error_check_sees_definitions_and_written_out_roots_of_means():
    assert len(error_definitions("def rmse(a, b):\n    return float(np.sqrt(np.mean((a - b) ** 2)))\n")) == 2
    assert len(error_definitions("def covered_rmse(img, ref):\nerr = math.sqrt(statistics.mean(x))\n")) == 2
    assert error_definitions("def test_platforms(m):\nse = x.std() / np.sqrt(len(x))\n"
                            "err = rms_error(a, b)\n") == []


def test_one_root_mean_square_in_the_tree():
    found = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        # this file holds the patterns and examples of them
        if rel.parts[0].startswith(".") or "out" in rel.parts or path in (RMSE_HOME, Path(__file__).resolve()):
            continue
        hits = error_definitions(path.read_text(errors="replace"))
        if hits:
            found[str(rel)] = hits
    assert found == {}


def test_the_one_error_measures_the_covered_pixels_on_the_8_bit_scale():
    from kernels.image_error import covered_rmse, rms_error
    assert rms_error([3.0, -4.0]) == np.sqrt(12.5)
    ref = np.zeros((2, 2, 4))
    ref[0, :, 3] = 1.0                          # the top row is covered, the bottom row is background
    img = ref.copy()
    img[0, 0, :3] = 0.1                         # 25.5 on the 8-bit scale, in 1 of the 2 covered pixels
    img[1, :, :3] = 1.0                         # off by the full scale outside the data: not counted
    img[0, 1, :3] = 7.0                         # clipped to the display range first
    assert np.isclose(covered_rmse(img, ref), np.sqrt((3 * 25.5 ** 2 + 3 * 255.0 ** 2) / 6))
    assert covered_rmse(img, np.zeros((2, 2, 4))) == 0.0       # nothing covered
