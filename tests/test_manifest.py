"""Checks of blender_manifest.toml with Blender's own extension CLI (offline, no Blender binary).

The CLI ships inside the ``bpy`` wheel (``bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py``);
it is located through ``importlib.util.find_spec("bpy")`` without importing bpy.  The test fails
(it does not skip) when the CLI cannot be found: run it in a venv that has bpy installed.
"""
from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
MANIFEST = REPO / "blender_manifest.toml"

PLATFORMS = ("linux-x64", "windows-x64", "macos-arm64")
PYTHON_TAGS = ("cp311", "cp313")  # Blender 4.2 - 5.0 / Blender 5.1+
BINARY_PROJECTS = ("pyopencl", "h5py")


def _bpy_scripts_dir() -> Path:
    spec = importlib.util.find_spec("bpy")
    assert spec is not None and spec.origin, (
        f"bpy is not installed for {sys.executable}; run the tests in .venv313 or .venv311")
    bpy_dir = Path(spec.origin).parent
    clis = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert clis, f"no */scripts/addons_core/bl_pkg/cli/blender_ext.py under {bpy_dir}"
    return clis[-1].parents[3]  # bpy/<ver>/scripts


def _cli() -> tuple[Path, Path]:
    """(blender_ext.py, tags.py); called inside the tests so a missing CLI is a test failure."""
    scripts = _bpy_scripts_dir()
    cli = scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    tags = scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    assert tags.is_file(), f"{tags} not found"
    return cli, tags


@pytest.fixture(scope="module")
def manifest() -> dict:
    with open(MANIFEST, "rb") as fh:
        return tomllib.load(fh)


def _validate(path: Path) -> None:
    blender_ext, tags = _cli()
    proc = subprocess.run(
        [sys.executable, str(blender_ext), "validate", str(path), "--valid-tags", str(tags)],
        capture_output=True, text=True, timeout=60,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    assert "Success" in output, output


def test_cli_validates_manifest(tmp_path):
    """The manifest on its own (copied next to a stub __init__.py) passes ``validate``."""
    (tmp_path / "blender_manifest.toml").write_bytes(MANIFEST.read_bytes())
    (tmp_path / "__init__.py").write_text("")
    _validate(tmp_path)


def test_cli_validates_source_dir():
    """The repository itself passes ``validate`` (manifest, tags, top-level __init__.py)."""
    _validate(REPO)


def _wheel_tags(path: str) -> tuple[str, str, str, str]:
    """(project, python tag, abi tag, platform tag) from a wheel path."""
    parts = Path(path).name.removesuffix(".whl").split("-")
    assert 5 <= len(parts) <= 6, path
    return parts[0].lower().replace("_", "-"), parts[-3], parts[-2], parts[-1]


def _matches_platform(platform_tag: str, platform: str) -> bool:
    tags = platform_tag.split(".")
    if platform == "linux-x64":
        return any(re.fullmatch(r"manylinux(1|2010|2014|_2_\d+)_x86_64", t) for t in tags)
    if platform == "windows-x64":
        return "win_amd64" in tags
    if platform == "macos-arm64":
        return any(re.fullmatch(r"macosx_\d+_\d+_(arm64|universal2)", t) for t in tags)
    raise AssertionError(platform)


def test_platforms(manifest):
    assert manifest.get("platforms") == list(PLATFORMS)


@pytest.mark.parametrize("project", BINARY_PROJECTS)
@pytest.mark.parametrize("python_tag", PYTHON_TAGS)
@pytest.mark.parametrize("platform", PLATFORMS)
def test_binary_wheels_for_every_target(manifest, project, python_tag, platform):
    found = [w for w in manifest.get("wheels", [])
             if _wheel_tags(w)[0] == project and _wheel_tags(w)[1] == python_tag
             and _matches_platform(_wheel_tags(w)[3], platform)]
    assert len(found) == 1, f"{project} {python_tag} {platform}: {found}"


def test_wheels_well_formed(manifest):
    wheels = manifest.get("wheels", [])
    assert wheels, "manifest lists no wheels (run tools/build_extension.py)"
    assert len(set(wheels)) == len(wheels)
    for w in wheels:
        assert w.startswith("./wheels/") and w.endswith(".whl"), w
    # One version per project, e.g. a single pure-Python wheel of plyfile.
    versions: dict[str, set[str]] = {}
    for w in wheels:
        versions.setdefault(_wheel_tags(w)[0], set()).add(Path(w).name.split("-")[1])
    assert {p: v for p, v in versions.items() if len(v) > 1} == {}


def test_no_numpy(manifest):
    # Blender ships numpy; bundling another one would break it.
    assert not [w for w in manifest.get("wheels", []) if _wheel_tags(w)[0] == "numpy"]


def test_blender_version_min(manifest):
    assert manifest["blender_version_min"] == "4.5.0"


def test_build_excludes(manifest):
    patterns = manifest["build"]["paths_exclude_pattern"]
    for pattern in (".*", "__pycache__/", "/tests/", "/tools/", "/benchmarks/", "/dist/", "/wheels/"):
        assert pattern in patterns, pattern


def test_build_script_manifest_rewrite_is_stable(manifest):
    """tools/build_extension.py rewrites only ``wheels``/``platforms`` and is idempotent."""
    spec = importlib.util.spec_from_file_location("build_extension", REPO / "tools" / "build_extension.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
    finally:
        sys.modules.pop(spec.name, None)
    text = MANIFEST.read_text(encoding="utf-8")
    assert module.render_manifest(text, manifest["wheels"], manifest["platforms"]) == text
    changed = tomllib.loads(module.render_manifest(text, ["./wheels/a-1-py3-none-any.whl"], ["linux-x64"]))
    assert changed["wheels"] == ["./wheels/a-1-py3-none-any.whl"] and changed["platforms"] == ["linux-x64"]
    for key in manifest:
        if key not in ("wheels", "platforms"):
            assert changed[key] == manifest[key], key
