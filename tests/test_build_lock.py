"""tools/build_extension.py builds from its lock file (tools/extension-wheels.lock).

The committed lock must fit every target and agree with blender_manifest.toml; a malformed or
mismatching lock, or a wheel whose sha256 differs from it, is refused with a message naming the
file; a build reads the lock and resolves nothing: it fetches exactly the locked files, even
where the index has newer ones. No network: the "index" is a folder of small wheels made here
(pip download --no-index --find-links, through the script's own Downloader). Runs in .venv313
or .venv311 (the bpy wheel's interpreter, whose pip does the downloads).
"""
from __future__ import annotations

import hashlib
import importlib.util
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "tools" / "build_extension.py"


@pytest.fixture(scope="module")
def be():
    spec = importlib.util.spec_from_file_location("build_extension", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
        assert module.import_packaging(), "neither packaging nor pip's vendored copy is importable"
        yield module
    finally:
        sys.modules.pop(spec.name, None)


def make_wheel(folder: Path, name: str, version: str, requires=(), payload: str = "") -> Path:
    """A small valid pure-Python wheel (METADATA, WHEEL, RECORD and one module)."""
    dist = f"{name.replace('-', '_')}-{version}"
    path = folder / f"{dist}-py3-none-any.whl"
    metadata = f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n" + "".join(
        f"Requires-Dist: {r}\n" for r in requires) + "\n"
    files = {
        f"{name.replace('-', '_')}.py": f"VERSION = {version!r}\n{payload}",
        f"{dist}.dist-info/METADATA": metadata,
        f"{dist}.dist-info/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
    }
    files[f"{dist}.dist-info/RECORD"] = "".join(f"{n},,\n" for n in files) + f"{dist}.dist-info/RECORD,,\n"
    folder.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as zf:
        for n, text in files.items():
            zf.writestr(n, text)
    return path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


ALL_TARGETS = ("cp311-linux-x64", "cp311-windows-x64", "cp311-macos-arm64",
               "cp313-linux-x64", "cp313-windows-x64", "cp313-macos-arm64")


def lock_text(wheels: dict, lock_version: int = 1) -> str:
    """A lock for ``wheels`` {(name, version): path}, each wheel serving every target."""
    lines = [f"lock_version = {lock_version}", 'pythons = ["3.11", "3.13"]',
             'platforms = ["linux-x64", "windows-x64", "macos-arm64"]']
    for (name, version), path in wheels.items():
        lines += ["", "[[package]]", f'name = "{name}"', f'version = "{version}"', "files = [",
                  f'  {{ file = "{path.name}", sha256 = "{digest(path)}", targets = '
                  + "[" + ", ".join(f'"{t}"' for t in ALL_TARGETS) + "] },", "]"]
    return "\n".join(lines) + "\n"


@pytest.fixture
def index(tmp_path):
    """A folder of wheels: the add-on's four requirements (pyopencl needing pytools), and
    newer versions of meshio and pytools that a build from the lock must not take."""
    folder = tmp_path / "index"
    locked = {
        ("pyopencl", "1.0"): make_wheel(folder, "pyopencl", "1.0", ["pytools>=1.0", "numpy>=1.20"]),
        ("pytools", "1.0"): make_wheel(folder, "pytools", "1.0"),
        ("meshio", "1.0"): make_wheel(folder, "meshio", "1.0"),
        ("plyfile", "1.0"): make_wheel(folder, "plyfile", "1.0"),
        ("h5py", "1.0"): make_wheel(folder, "h5py", "1.0"),
    }
    make_wheel(folder, "meshio", "2.0")
    make_wheel(folder, "pytools", "9.0")
    return folder, locked


# ---- the committed lock --------------------------------------------------------------------

def test_committed_lock_fits_every_target_and_is_what_the_manifest_bundles(be):
    locked = be.read_lock(be.LOCK)
    be.check_lock(locked, be.LOCK)
    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert sorted(manifest["wheels"]) == sorted(f"./wheels/{w.filename}" for w in locked)
    # one version per project, and the binary projects have a wheel per Python and platform
    versions = {}
    for w in locked:
        versions.setdefault(w.name, set()).add(w.version)
    assert all(len(v) == 1 for v in versions.values()), versions
    for project in ("pyopencl", "h5py"):
        assert {t.key for w in locked if w.name == project for t in w.targets} == set(ALL_TARGETS)
        assert len([w for w in locked if w.name == project]) == 6
    assert not {"numpy", "requests"} & set(versions)            # Blender ships those


def test_refresh_writes_a_lock_the_build_reads(be, tmp_path, index):
    """render_lock (what --refresh-lock writes) gives back the resolved files, hashes and targets."""
    folder, locked = index
    chosen = {name: be.Choice(be.pk.version.Version(version), {t: be.Wheel(path) for t in be.TARGETS})
              for (name, version), path in locked.items()}
    lock = tmp_path / "extension-wheels.lock"
    lock.write_text(be.render_lock(chosen, folder))
    read = be.read_lock(lock)
    be.check_lock(read, lock)
    assert {(w.name, w.version, w.filename, w.sha256) for w in read} == {
        (name, version, path.name, digest(path)) for (name, version), path in locked.items()}
    assert all({t.key for t in w.targets} == set(ALL_TARGETS) for w in read)


# ---- malformed or mismatching locks are refused, naming the file ------------------------------

def _refused(be, path: Path, *needles):
    with pytest.raises(be.BuildError) as info:
        be.check_lock(be.read_lock(path), path)
    message = str(info.value)
    assert str(path) in message, message
    for needle in needles:
        assert needle in message, message
    return message


def test_malformed_locks_are_refused_with_the_file_and_the_problem(be, tmp_path, index):
    folder, locked = index
    good = lock_text(locked)
    lock = tmp_path / "extension-wheels.lock"

    lock.write_text("lock_version = 1\n[[package]\n")
    _refused(be, lock, "not valid TOML")
    lock.write_text(lock_text(locked, lock_version=7))
    _refused(be, lock, "lock_version 7")
    _refused(be, tmp_path / "absent.lock", "no lock file", "--refresh-lock")
    lock.write_text(good.replace('pythons = ["3.11", "3.13"]', 'pythons = ["3.11", "3.12"]'))
    _refused(be, lock, "locked for pythons ['3.11', '3.12']", "--refresh-lock")

    meshio = locked[("meshio", "1.0")]
    lock.write_text(good.replace(f'sha256 = "{digest(meshio)}"', 'sha256 = "abc"'))
    _refused(be, lock, meshio.name, "not 64 hex digits")
    lock.write_text(good.replace(f'file = "{meshio.name}"', 'file = "meshio-1.0.tar.gz"'))
    _refused(be, lock, "meshio-1.0.tar.gz", "not a wheel file name")
    lock.write_text(good.replace(f'file = "{meshio.name}"', 'file = "meshio-3.0-py3-none-any.whl"'))
    _refused(be, lock, "meshio-3.0-py3-none-any.whl: not meshio 1.0")
    lock.write_text(good.replace('"cp313-macos-arm64"] },', '"cp313-macos-arm64", "cp312-linux-x64"] },', 1))
    _refused(be, lock, "cp312-linux-x64")
    # a lock that parses but does not serve every target
    without_h5py = {k: v for k, v in locked.items() if k[0] != "h5py"}
    lock.write_text(lock_text(without_h5py))
    _refused(be, lock, "no wheel of h5py for cp311-linux-x64", "no wheel of h5py for cp313-macos-arm64")
    lock.write_text(good.replace(
        f'{{ file = "{meshio.name}"',
        '{ file = "meshio-1.0-cp311-cp311-win_amd64.whl", sha256 = "' + "0" * 64 + '", '
        'targets = ["cp311-linux-x64"] },\n  ' + f'{{ file = "{meshio.name}"'))
    _refused(be, lock, "meshio-1.0-cp311-cp311-win_amd64.whl does not run on cp311-linux-x64",
             "meshio has several wheels for cp311-linux-x64")


# ---- wheels whose sha256 differs from the lock are refused --------------------------------------

def _downloader(be, tmp_path, folder):
    tmp = tmp_path / "pip-tmp"
    tmp.mkdir(exist_ok=True)
    return be.Downloader(Path(sys.executable), tmp, None, True, 1, find_links=folder)


def test_a_wheel_whose_sha256_differs_is_refused(be, tmp_path, index):
    folder, locked = index
    lock = tmp_path / "extension-wheels.lock"
    lock.write_text(lock_text(locked))
    wheels_dir = tmp_path / "wheels"
    # offline: a file in wheels/ with the locked name and other bytes
    wheels_dir.mkdir()
    plyfile = locked[("plyfile", "1.0")]
    for path in locked.values():
        (wheels_dir / path.name).write_bytes(path.read_bytes())
    make_wheel(wheels_dir, "plyfile", "1.0", payload="TAMPERED = True\n")
    with pytest.raises(be.BuildError) as info:
        be.locked_wheels(lock, wheels_dir, None)
    assert str(wheels_dir / plyfile.name) in str(info.value) and "not the locked" in str(info.value)
    # offline with the file missing: refused, naming it
    (wheels_dir / plyfile.name).unlink()
    with pytest.raises(be.BuildError, match=plyfile.name.replace(".", r"\.")):
        be.locked_wheels(lock, wheels_dir, None)
    # online: the index serves other bytes under the locked name, pip's hash check refuses them
    make_wheel(folder, "plyfile", "1.0", payload="TAMPERED = True\n")
    with pytest.raises(be.BuildError) as info:
        be.locked_wheels(lock, wheels_dir, _downloader(be, tmp_path, folder))
    assert plyfile.name in str(info.value) and "hash" in str(info.value).lower(), str(info.value)
    assert not (wheels_dir / plyfile.name).exists()            # nothing unchecked is kept


# ---- a build fetches the locked files and resolves nothing ---------------------------------------

def test_build_takes_the_locked_wheels_and_resolves_nothing(be, tmp_path, index, monkeypatch):
    folder, locked = index
    lock = tmp_path / "extension-wheels.lock"
    lock.write_text(lock_text(locked))
    repo = tmp_path / "repo"
    repo.mkdir()
    manifest = repo / "blender_manifest.toml"
    manifest.write_text((REPO / "blender_manifest.toml").read_text(encoding="utf-8"), encoding="utf-8")
    monkeypatch.setattr(be, "REPO", repo)
    monkeypatch.setattr(be, "MANIFEST", manifest)
    monkeypatch.setattr(be, "WHEELS_DIR", repo / "wheels")

    def no_resolving(*args, **kwargs):
        raise AssertionError("a build from the lock resolved versions")

    monkeypatch.setattr(be, "resolve", no_resolving)
    monkeypatch.setattr(be.Downloader, "download", no_resolving)
    calls = []
    download_locked = be.Downloader.download_locked
    monkeypatch.setattr(be.Downloader, "download_locked",
                        lambda self, w: calls.append(w.filename) or download_locked(self, w))
    args = ["--venv", sys.prefix, "--lock", str(lock), "--find-links", str(folder), "--no-build"]
    assert be.main(args) == 0
    expected = sorted(p.name for p in locked.values())
    assert sorted(calls) == expected                               # one hash-checked download each
    assert sorted(p.name for p in (repo / "wheels").iterdir()) == expected
    assert tomllib.loads(manifest.read_text())["wheels"] == [f"./wheels/{n}" for n in expected]
    # again: the files in wheels/ match the lock, nothing is downloaded; --offline works too
    calls.clear()
    assert be.main(args) == 0 and calls == []
    assert be.main(["--venv", sys.prefix, "--lock", str(lock), "--offline", "--no-build"]) == 0
    # the manifest names exactly the locked versions, not the newer ones in the index
    text = manifest.read_text()
    assert "meshio-1.0-" in text and "meshio-2.0" not in text and "pytools-9.0" not in text
