#!/usr/bin/env python3
"""Build the installable Blender extension zips of the SPH Stochastic Renderer.

Usage::

    python3 tools/build_extension.py [--venv PATH] [--offline] [--no-build] [--refresh-lock]

Steps:

1. Fetch the wheels pinned in ``tools/extension-wheels.lock`` into ``wheels/``: for each
   package its version and, per Python / platform target, the wheel's file name and sha256.
   A wheel already in ``wheels/`` is used when its sha256 matches the lock; any other is
   downloaded with ``pip download --require-hashes`` (exactly the locked version, file and hash)
   and checked again. A file whose sha256 differs from the lock is refused: the build stops.
   The same sources give the same zips, whatever PyPI publishes later.
2. Rewrite the ``wheels`` and ``platforms`` keys of ``blender_manifest.toml`` (nothing else).
3. Run the extension CLI that ships inside the ``bpy`` wheel of a virtual environment
   (``bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py``; no Blender binary needed):
   ``validate`` on the source directory, ``build --split-platforms`` into ``dist/``, then
   ``validate`` on every produced zip, and list the zips (name, size, bundled wheels).

``--refresh-lock`` resolves the wheels anew before step 1 and rewrites the lock: the run-time
dependencies of the add-on (``pyopencl``, ``meshio``, ``plyfile``, ``h5py`` and, recursively,
everything their wheel METADATA ``Requires-Dist`` asks for on that target) for CPython 3.11
(Blender 4.2 - 5.0) and CPython 3.13 (Blender 5.1+) on linux-x64, windows-x64 and macos-arm64,
downloaded unmodified with ``pip download --only-binary=:all: --no-deps --python-version X
--platform ...``. Every project is pinned to the newest version that exists for all targets that
need it and whose requirements on packages Blender already ships (numpy, requests, ...) are met
by the numpy that the matching Blender bundles; packages Blender ships are never downloaded.
Pure-Python wheels are kept once. Commit the new lock with the change that needs it.

``--offline`` downloads nothing: every locked wheel must be in ``wheels/`` with its sha256.
Any failure exits with a non-zero status.

Runs with any Python >= 3.11 (it needs ``packaging``; if neither ``packaging`` nor pip's vendored
copy can be imported it re-runs itself with the virtual environment's interpreter).
"""
from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import hashlib
import importlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

if sys.version_info < (3, 11):  # tomllib, and the extension CLI needs 3.11 too
    sys.exit("build_extension.py needs Python >= 3.11")

import tomllib  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
MANIFEST = REPO / "blender_manifest.toml"
WHEELS_DIR = REPO / "wheels"
LOCK = REPO / "tools" / "extension-wheels.lock"
LOCK_VERSION = 1
DEFAULT_VENV_NAME = ".venv313"
DEFAULT_INDEX_URL = "https://pypi.org/simple"

# Top-level run-time requirements of the add-on.
ROOT_REQUIREMENTS = ("pyopencl", "meshio", "plyfile", "h5py")

# Packages every supported Blender (4.5 and later) already bundles in its Python: never bundle them.
# (Blender 4.2+ ships numpy, requests with its dependencies, Cython and zstandard; the ``bpy``
# wheel's own Requires-Dist mirrors that list.)
BLENDER_BUNDLED = frozenset({
    "numpy", "requests", "urllib3", "certifi", "idna", "charset-normalizer", "cython", "zstandard",
})
# The numpy that Blender bundles per Python version.  Requirements of the bundled wheels on numpy must
# hold for it.  Blender 4.2 - 5.0 (Python 3.11) ship numpy 1.26.4 (the bpy 4.5 wheel requires
# ``numpy<2.0,>=1.26``); Blender 5.1+ (Python 3.13) ship numpy 2.x (bpy 5.3 requires ``numpy<3.0,>=2.2``,
# 2.2.0 is the conservative lower bound).
BLENDER_NUMPY = {"3.11": "1.26.4", "3.13": "2.2.0"}

PYTHON_VERSIONS = ("3.11", "3.13")

# glibc 2.28 is the floor of Blender's Linux builds; wheels for older glibc run there as well.
_LINUX_PLATFORMS = tuple(
    [f"manylinux_2_{minor}_x86_64" for minor in range(28, 4, -1)]
    + ["manylinux2014_x86_64", "manylinux2010_x86_64", "manylinux1_x86_64"]
)
# Blender 4.5 needs macOS 11.2; pip expands ``macosx_11_0_arm64`` to every compatible macOS tag.
MACOS_MIN = (11, 0)

# Blender platform -> (pip --platform values, environment markers).
PLATFORMS: dict[str, tuple[tuple[str, ...], dict[str, str]]] = {
    "linux-x64": (
        _LINUX_PLATFORMS,
        {"sys_platform": "linux", "platform_system": "Linux", "os_name": "posix", "platform_machine": "x86_64"},
    ),
    "windows-x64": (
        ("win_amd64",),
        {"sys_platform": "win32", "platform_system": "Windows", "os_name": "nt", "platform_machine": "AMD64"},
    ),
    "macos-arm64": (
        (f"macosx_{MACOS_MIN[0]}_{MACOS_MIN[1]}_arm64",),
        {"sys_platform": "darwin", "platform_system": "Darwin", "os_name": "posix", "platform_machine": "arm64"},
    ),
}

# Paths (first path component in the zip) that must never end up in a built package.
FORBIDDEN_TOP_LEVEL = re.compile(
    r"^(\.venv[^/]*|\.git|\.ci|\.pytest_cache|tests|benchmarks|tools|dist|build|__pycache__)(/|$)"
)


class BuildError(Exception):
    pass


def log(msg: str = "") -> None:
    print(msg, flush=True)


# -----------------------------------------------------------------------------
# packaging (installed copy, pip's vendored copy, or re-run in the venv)

pk = None  # namespace with markers, requirements, specifiers, version, utils, tags


def import_packaging() -> bool:
    global pk
    for base in ("packaging", "pip._vendor.packaging"):
        try:
            mods = {m: importlib.import_module(f"{base}.{m}")
                    for m in ("markers", "requirements", "specifiers", "version", "utils", "tags")}
        except ImportError:
            continue
        pk = argparse.Namespace(**mods)
        return True
    return False


# -----------------------------------------------------------------------------
# Locating the extension CLI inside the bpy wheel

@dataclasses.dataclass
class BpyTools:
    python: Path      # the venv's interpreter
    cli: Path         # .../bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py
    tags: Path        # .../bpy/<ver>/scripts/modules/_bpy_internal/extensions/tags.py
    bpy_version: str  # "5.3"


def find_venv(arg: str | None) -> Path:
    if arg:
        venv = Path(arg).expanduser().resolve()
        if not venv.is_dir():
            raise BuildError(f"--venv {arg}: not a directory")
        return venv
    for candidate in (REPO / DEFAULT_VENV_NAME, REPO.parent / DEFAULT_VENV_NAME):
        if candidate.is_dir():
            return candidate
    raise BuildError(f"no {DEFAULT_VENV_NAME} in {REPO} or {REPO.parent}; pass --venv PATH (a venv with bpy installed)")


def find_bpy_tools(venv: Path) -> BpyTools:
    pythons = [venv / "bin" / "python3", venv / "bin" / "python", venv / "Scripts" / "python.exe"]
    python = next((p for p in pythons if p.exists()), None)
    if python is None:
        raise BuildError(f"{venv}: no Python interpreter (bin/python3 or Scripts/python.exe)")
    site_dirs = sorted(venv.glob("lib/python3*/site-packages")) + sorted(venv.glob("Lib/site-packages"))
    for site in site_dirs:
        clis = sorted((site / "bpy").glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        for cli in clis:
            ver_dir = cli.parents[4]  # bpy/<ver>
            tags = ver_dir / "scripts" / "modules" / "_bpy_internal" / "extensions" / "tags.py"
            if not tags.is_file():
                raise BuildError(f"{tags} not found (needed for --valid-tags)")
            return BpyTools(python=python, cli=cli, tags=tags, bpy_version=ver_dir.name)
    raise BuildError(f"{venv}: no bpy wheel with bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py installed")


# -----------------------------------------------------------------------------
# Targets, tags and markers

@dataclasses.dataclass(frozen=True)
class Target:
    platform: str  # Blender platform, e.g. "linux-x64"
    python: str    # "3.11"

    @property
    def key(self) -> str:
        return f"cp{self.python.replace('.', '')}-{self.platform}"

    @property
    def pip_platforms(self) -> tuple[str, ...]:
        return PLATFORMS[self.platform][0]

    def marker_env(self) -> dict[str, str]:
        env = dict(PLATFORMS[self.platform][1])
        env.update(
            implementation_name="cpython",
            implementation_version=f"{self.python}.0",
            platform_python_implementation="CPython",
            platform_release="",
            platform_version="",
            python_full_version=f"{self.python}.0",
            python_version=self.python,
            extra="",
        )
        return env

    def supported_tags(self) -> set:
        ver = tuple(int(x) for x in self.python.split("."))
        interp = f"cp{ver[0]}{ver[1]}"
        if self.platform == "macos-arm64":
            plats = list(pk.tags.mac_platforms(MACOS_MIN, "arm64"))
        else:
            plats = list(self.pip_platforms)
        return set(pk.tags.cpython_tags(ver, abis=[interp], platforms=plats)) | set(
            pk.tags.compatible_tags(ver, interp, plats))


TARGETS = tuple(Target(plat, py) for py in PYTHON_VERSIONS for plat in PLATFORMS)


def canon(name: str) -> str:
    return pk.utils.canonicalize_name(name)


@dataclasses.dataclass(frozen=True)
class Wheel:
    path: Path

    @property
    def filename(self) -> str:
        return self.path.name

    def parsed(self):
        return pk.utils.parse_wheel_filename(self.filename)

    @property
    def project(self) -> str:
        return canon(self.parsed()[0])

    @property
    def version(self):
        return self.parsed()[1]

    @property
    def is_pure(self) -> bool:
        return all(t.platform == "any" for t in self.parsed()[3])

    def supports(self, target: Target, _cache: dict = {}) -> bool:  # noqa: B006 - per-target tag cache
        supported = _cache.get(target)
        if supported is None:
            supported = _cache[target] = target.supported_tags()
        return any(tag in supported for tag in self.parsed()[3])

    def requires_dist(self) -> list[str]:
        with zipfile.ZipFile(self.path) as zf:
            names = [n for n in zf.namelist() if re.fullmatch(r"[^/]+\.dist-info/METADATA", n)]
            if len(names) != 1:
                raise BuildError(f"{self.filename}: expected one .dist-info/METADATA, found {names}")
            text = zf.read(names[0]).decode("utf-8")
        header = text.split("\n\n", 1)[0]
        return [line.split(":", 1)[1].strip() for line in header.splitlines() if line.startswith("Requires-Dist:")]

    def dependencies(self, target: Target) -> list:
        """Requirements of this wheel that apply on ``target`` (no extras)."""
        env = target.marker_env()
        deps = []
        for line in self.requires_dist():
            req = pk.requirements.Requirement(line)
            if req.marker is not None and not req.marker.evaluate(env):
                continue
            deps.append(req)
        return deps

    def bundled_conflicts(self, target: Target) -> list[str]:
        """Requirements on packages Blender bundles that the bundled version does not meet."""
        problems = []
        for req in self.dependencies(target):
            if canon(req.name) == "numpy" and req.specifier:
                bundled = BLENDER_NUMPY[target.python]
                if not req.specifier.contains(bundled, prereleases=True):
                    problems.append(f"{req} (Blender with Python {target.python} ships numpy {bundled})")
        return problems


# -----------------------------------------------------------------------------
# Downloading and resolving

class Downloader:
    """pip download from ``index_url`` (None: pip's own), or with ``find_links`` and no index
    from a local folder of wheels (what the tests use: no network)."""

    def __init__(self, pip_python: Path, tmp_root: Path, index_url: str | None, isolate: bool, jobs: int,
                 find_links: Path | None = None):
        self.pip_python = pip_python
        self.tmp_root = tmp_root
        self.index_url = index_url
        self.find_links = find_links
        self.env = dict(os.environ)
        if isolate:
            # Only the chosen index: no local pip.conf indexes / find-links / constraints.
            self.env["PIP_CONFIG_FILE"] = os.devnull
            for key in ("PIP_FIND_LINKS", "PIP_EXTRA_INDEX_URL", "PIP_INDEX_URL", "PIP_NO_INDEX",
                        "PIP_CONSTRAINT", "PIP_REQUIREMENT", "PIP_ONLY_BINARY", "PIP_NO_BINARY", "PIP_PRE"):
                self.env.pop(key, None)
        self.env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=jobs)
        self.calls = 0

    def _pip_download(self, target: Target, dest: Path, *requirement: str):
        cmd = [str(self.pip_python), "-m", "pip", "download", "--only-binary=:all:", "--no-deps",
               "--python-version", target.python, "--implementation", "cp",
               *[f"--platform={p}" for p in target.pip_platforms],
               "--dest", str(dest), "--progress-bar", "off", "-q"]
        if self.find_links is not None:
            cmd += ["--no-index", "--find-links", str(self.find_links)]
        elif self.index_url:
            cmd += ["--index-url", self.index_url]
        cmd += list(requirement)
        self.calls += 1
        return subprocess.run(cmd, env=self.env, capture_output=True, text=True)

    def download_locked(self, locked: "LockedWheel") -> Path:
        """The locked wheel, downloaded in pip's hash-checking mode (pip refuses another
        hash); the caller checks the file name and hash again."""
        dest = Path(tempfile.mkdtemp(dir=self.tmp_root))
        requirements = dest / "requirements.txt"
        requirements.write_text(f"{locked.name}=={locked.version} --hash=sha256:{locked.sha256}\n")
        proc = self._pip_download(locked.first_target, dest, "--require-hashes", "-r", str(requirements))
        if proc.returncode != 0:
            raise BuildError(f"pip download of the locked {locked.filename} failed:\n"
                             f"{(proc.stderr + proc.stdout).strip()}")
        files = list(dest.glob("*.whl"))
        if [f.name for f in files] != [locked.filename]:
            raise BuildError(f"pip download {locked.name}=={locked.version} for {locked.first_target.key} gave "
                             f"{[f.name for f in files]}, the lock names {locked.filename}: refresh the lock")
        return files[0]

    def download(self, requirement: str, target: Target) -> Wheel | None:
        """Newest wheel matching ``requirement`` for ``target``; None when there is none."""
        dest = Path(tempfile.mkdtemp(dir=self.tmp_root))
        proc = self._pip_download(target, dest, requirement)
        if proc.returncode != 0:
            err = proc.stderr + proc.stdout
            if "No matching distribution found" in err or "Could not find a version" in err:
                return None
            raise BuildError(f"pip download {requirement!r} for {target.key} failed:\n{err.strip()}")
        files = list(dest.glob("*.whl"))
        if len(files) != 1:
            raise BuildError(f"pip download {requirement!r} for {target.key}: expected one wheel, got {files}")
        return Wheel(files[0])

    def download_all(self, requirement: str, targets) -> dict:
        futures = {t: self.pool.submit(self.download, requirement, t) for t in targets}
        return {t: f.result() for t, f in futures.items()}


@dataclasses.dataclass
class Choice:
    version: object
    wheels: dict  # Target -> Wheel


def resolve_one(dl: Downloader, name: str, spec, targets: frozenset) -> Choice:
    """Newest version of ``name`` within ``spec`` that has a wheel for every target in ``targets``."""
    excluded: list[str] = []
    while True:
        clauses = [str(s) for s in spec] + [f"!={v}" for v in excluded]
        requirement = name + ",".join(clauses)
        found = dl.download_all(requirement, targets)
        missing = [t.key for t, w in found.items() if w is None]
        if missing:
            raise BuildError(f"no binary wheel of {requirement!r} for {', '.join(sorted(missing))}")
        newest = min(w.version for w in found.values())
        behind = [t for t, w in found.items() if w.version != newest]
        if behind:
            again = dl.download_all(f"{name}=={newest}", behind)
            if any(w is None for w in again.values()):
                excluded.append(str(newest))  # not available everywhere
                continue
            found.update(again)
        conflicts = [f"{t.key}: {c}" for t, w in found.items() for c in w.bundled_conflicts(t)]
        if conflicts:
            log(f"  {name} {newest}: skipped, " + "; ".join(sorted(set(c.split(': ', 1)[1] for c in conflicts))))
            excluded.append(str(newest))
            continue
        return Choice(newest, found)


def resolve(dl: Downloader) -> dict[str, Choice]:
    chosen: dict[str, Choice] = {}
    while True:
        # Demands: project -> (targets needing it, combined specifier, who asks)
        demands: dict[str, list] = {}

        def demand(req_name: str, spec, target: Target, by: str) -> None:
            name = canon(req_name)
            if name in BLENDER_BUNDLED:
                return
            entry = demands.setdefault(name, [set(), pk.specifiers.SpecifierSet(), set()])
            entry[0].add(target)
            entry[1] &= spec
            entry[2].add(by)

        for target in TARGETS:
            for root in ROOT_REQUIREMENTS:
                demand(root, pk.specifiers.SpecifierSet(), target, "add-on")
        for name, choice in chosen.items():
            for target, wheel in choice.wheels.items():
                for req in wheel.dependencies(target):
                    demand(req.name, req.specifier, target, f"{name} {choice.version}")

        changed = False
        for name in list(chosen):
            if name not in demands:
                del chosen[name]
                changed = True
        for name, (targets, spec, by) in sorted(demands.items()):
            old = chosen.get(name)
            if old is not None and set(old.wheels) == targets and spec.contains(old.version, prereleases=True):
                continue
            log(f"resolving {name}{spec or ''} for {len(targets)} target(s) (required by {', '.join(sorted(by))})")
            chosen[name] = resolve_one(dl, name, spec, frozenset(targets))
            log(f"  -> {name} {chosen[name].version}: "
                + ", ".join(sorted({w.filename for w in chosen[name].wheels.values()})))
            changed = True
        if not changed:
            return chosen


# -----------------------------------------------------------------------------
# Checking a set of wheels (used online after resolving and for --offline)

def check_wheel_set(wheels: list[Wheel]) -> list[Wheel]:
    """Walk the dependencies from the add-on's requirements for every target through ``wheels``.

    Raises on anything missing or inconsistent; returns the wheels that are needed (sorted), so that
    unrelated files lying in wheels/ are not bundled.
    """
    errors = []
    valid: list[Wheel] = []
    for w in wheels:
        try:
            w.parsed()
            zipfile.ZipFile(w.path).close()
        except (zipfile.BadZipFile, OSError, ValueError, pk.utils.InvalidWheelFilename) as ex:
            log(f"WARNING: ignoring {w.filename}: {ex}")
            continue
        valid.append(w)
    needed: dict[str, Wheel] = {}
    for target in TARGETS:
        present: dict[str, list[Wheel]] = {}
        for w in valid:
            if w.supports(target):
                present.setdefault(w.project, []).append(w)
        todo = [(canon(r), pk.specifiers.SpecifierSet(), "add-on") for r in ROOT_REQUIREMENTS]
        seen: set[str] = set()
        while todo:
            name, spec, by = todo.pop()
            if name in BLENDER_BUNDLED:
                continue
            candidates = present.get(name, [])
            if len(candidates) != 1:
                errors.append(f"{target.key}: {by} needs {name}{spec}, found "
                              + (", ".join(w.filename for w in candidates) or "no wheel"))
                continue
            w = candidates[0]
            if not spec.contains(w.version, prereleases=True):
                errors.append(f"{target.key}: {by} needs {name}{spec}, have {w.filename}")
            if name in seen:
                continue
            seen.add(name)
            needed[w.filename] = w
            errors += [f"{target.key}: {w.filename} needs {c}" for c in w.bundled_conflicts(target)]
            todo += [(canon(r.name), r.specifier, w.filename) for r in w.dependencies(target)]
    by_project: dict[str, set[str]] = {}
    for w in needed.values():
        by_project.setdefault(w.project, set()).add(str(w.version))
    errors += [f"{name}: several versions {sorted(v)}" for name, v in sorted(by_project.items()) if len(v) > 1]
    if errors:
        raise BuildError("wheel set is inconsistent:\n  " + "\n  ".join(errors))
    for w in valid:
        if w.filename not in needed:
            log(f"WARNING: {w.filename} is not needed by any target, not bundled")
    return sorted(needed.values(), key=lambda w: w.filename)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def install_wheels(chosen: dict[str, Choice]) -> list[Wheel]:
    """Copy the resolved wheels into wheels/ and drop stale *.whl files there."""
    WHEELS_DIR.mkdir(exist_ok=True)
    keep: dict[str, Path] = {}
    for choice in chosen.values():
        for wheel in choice.wheels.values():
            keep.setdefault(wheel.filename, wheel.path)
    for filename, src in sorted(keep.items()):
        dst = WHEELS_DIR / filename
        if not dst.exists() or sha256(dst) != sha256(src):
            shutil.copyfile(src, dst)
    for stale in WHEELS_DIR.glob("*.whl"):
        if stale.name not in keep:
            log(f"removing stale {stale.relative_to(REPO)}")
            stale.unlink()
    return [Wheel(WHEELS_DIR / f) for f in sorted(keep)]


# -----------------------------------------------------------------------------
# The lock file: what the build bundles, pinned (read by every build, written by --refresh-lock)

TARGET_BY_KEY = {t.key: t for t in TARGETS}
_SHA256 = re.compile(r"[0-9a-f]{64}")


@dataclasses.dataclass(frozen=True)
class LockedWheel:
    name: str              # canonical project name
    version: str
    filename: str
    sha256: str
    targets: tuple         # Target, those this file serves

    @property
    def first_target(self) -> Target:
        return self.targets[0]


def read_lock(path: Path = LOCK) -> list[LockedWheel]:
    """The locked wheels; BuildError naming the lock and the problem if it is absent or malformed."""
    if not path.is_file():
        raise BuildError(f"{path}: no lock file: run `python3 tools/build_extension.py --refresh-lock`")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as ex:
        raise BuildError(f"{path}: not valid TOML: {ex}") from None
    if data.get("lock_version") != LOCK_VERSION:
        raise BuildError(f"{path}: lock_version {data.get('lock_version')!r}, this script reads {LOCK_VERSION}")
    for key, ours in (("pythons", list(PYTHON_VERSIONS)), ("platforms", list(PLATFORMS))):
        if data.get(key) != ours:
            raise BuildError(f"{path}: locked for {key} {data.get(key)!r}, this script builds for {ours}: "
                             "run --refresh-lock")
    out, problems = [], []
    for package in data.get("package", []):
        name, version = package.get("name"), package.get("version")
        for entry in package.get("files", []):
            filename, digest = entry.get("file", ""), entry.get("sha256", "")
            keys = entry.get("targets", [])
            try:
                parsed = pk.utils.parse_wheel_filename(filename)
            except (pk.utils.InvalidWheelFilename, TypeError):
                problems.append(f"{name}: {filename!r} is not a wheel file name")
                continue
            if canon(parsed[0]) != canon(name or "") or str(parsed[1]) != str(version):
                problems.append(f"{filename}: not {name} {version}")
            if not _SHA256.fullmatch(digest):
                problems.append(f"{filename}: sha256 {digest!r} is not 64 hex digits")
            unknown = [k for k in keys if k not in TARGET_BY_KEY]
            if unknown or not keys:
                problems.append(f"{filename}: targets {keys} (known: {sorted(TARGET_BY_KEY)})")
                continue
            out.append(LockedWheel(canon(name), str(version), filename, digest,
                                   tuple(TARGET_BY_KEY[k] for k in keys)))
    if problems:
        raise BuildError(f"{path}:\n  " + "\n  ".join(problems))
    return out


def check_lock(locked: list[LockedWheel], path: Path = LOCK) -> None:
    """The lock serves every target: each of the add-on's requirements has one wheel per
    target, no project two, and every wheel's tags fit the targets it is locked for (what the
    wheels in turn require is checked on the files, check_wheel_set)."""
    problems = []
    serving: dict[tuple, list[str]] = {}
    for w in locked:
        wheel = Wheel(Path(w.filename))
        for target in w.targets:
            serving.setdefault((w.name, target.key), []).append(w.filename)
            if not wheel.supports(target):
                problems.append(f"{w.filename} does not run on {target.key}")
    for target in TARGETS:
        for root in ROOT_REQUIREMENTS:
            if (canon(root), target.key) not in serving:
                problems.append(f"no wheel of {root} for {target.key}")
    problems += [f"{name} has several wheels for {key}: {files}"
                 for (name, key), files in sorted(serving.items()) if len(files) > 1]
    if problems:
        raise BuildError(f"{path} does not fit the targets {sorted(TARGET_BY_KEY)} "
                         "(run --refresh-lock):\n  " + "\n  ".join(problems))


def render_lock(chosen: dict[str, Choice], wheels_dir: Path = WHEELS_DIR) -> str:
    """The lock file's text for the resolved wheels (their files in ``wheels_dir``)."""
    lines = ["# The wheels bundled into the extension zips, pinned: tools/build_extension.py fetches exactly",
             "# these files and refuses any whose sha256 differs. Written by",
             "# `python3 tools/build_extension.py --refresh-lock` (newest versions that fit every target).",
             f"lock_version = {LOCK_VERSION}",
             "pythons = [{}]".format(", ".join(f'"{p}"' for p in PYTHON_VERSIONS)),
             "platforms = [{}]".format(", ".join(f'"{p}"' for p in PLATFORMS))]
    for name, choice in sorted(chosen.items()):
        targets_of: dict[str, list[str]] = {}
        for target in TARGETS:
            wheel = choice.wheels.get(target)
            if wheel is not None:
                targets_of.setdefault(wheel.filename, []).append(target.key)
        lines += ["", "[[package]]", f'name = "{name}"', f'version = "{choice.version}"', "files = ["]
        for filename, keys in sorted(targets_of.items()):
            targets = ", ".join(f'"{k}"' for k in keys)
            lines.append(f'  {{ file = "{filename}", sha256 = "{sha256(wheels_dir / filename)}", '
                         f'targets = [{targets}] }},')
        lines.append("]")
    return "\n".join(lines) + "\n"


def fetch_locked(locked: list[LockedWheel], wheels_dir: Path, downloader: "Downloader | None") -> list[Wheel]:
    """The locked wheels in ``wheels_dir``, each checked against its sha256: a file already
    there is used if it matches; a missing one, or one that does not match, is downloaded
    (``downloader`` None: BuildError instead) and must match. Any mismatch is refused."""
    wheels_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for w in locked:
        path = wheels_dir / w.filename
        if path.is_file():
            digest = sha256(path)
            if digest == w.sha256:
                out.append(Wheel(path))
                continue
            if downloader is None:
                raise BuildError(f"{path}: sha256 {digest} is not the locked {w.sha256}: refused "
                                 "(delete the file to download it again, or refresh the lock)")
            log(f"WARNING: {path.name}: sha256 {digest} is not the locked one: downloading it again")
        elif downloader is None:
            raise BuildError(f"--offline: the locked {w.filename} is not in {wheels_dir}")
        fetched = downloader.download_locked(w)
        digest = sha256(fetched)
        if digest != w.sha256:
            raise BuildError(f"{w.filename}: the download's sha256 {digest} is not the locked {w.sha256}: refused")
        shutil.copyfile(fetched, path)
        out.append(Wheel(path))
    return out


def locked_wheels(lock: Path, wheels_dir: Path, downloader: "Downloader | None") -> list[Wheel]:
    """Read and check the lock, fetch and verify its wheels: what every build bundles."""
    locked = read_lock(lock)
    check_lock(locked, lock)
    return fetch_locked(locked, wheels_dir, downloader)


# -----------------------------------------------------------------------------
# Manifest

_TOP_KEY = re.compile(r"^\s*(wheels|platforms)\s*=")


def _bracket_depth(line: str) -> int:
    code = re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', '""', line).split("#", 1)[0]
    return code.count("[") - code.count("]")


def render_manifest(text: str, wheels: list[str], platforms: list[str]) -> str:
    lines = text.splitlines(keepends=True)
    out: list[str] = []
    insert_at = None
    first_table = None
    i = 0
    while i < len(lines):
        line = lines[i]
        if first_table is None and line.lstrip().startswith("["):
            first_table = len(out)
        if first_table is None and _TOP_KEY.match(line):
            if insert_at is None:
                insert_at = len(out)
            depth = _bracket_depth(line)
            i += 1
            while depth > 0 and i < len(lines):
                depth += _bracket_depth(lines[i])
                i += 1
            continue
        out.append(line)
        i += 1
    block = ["platforms = [{}]\n".format(", ".join(f'"{p}"' for p in platforms)), "wheels = [\n"]
    block += [f'  "{w}",\n' for w in wheels]
    block += ["]\n"]
    if insert_at is None:
        if first_table is None:
            first_table = len(out)
        insert_at = first_table
        while insert_at > 0 and not out[insert_at - 1].strip():
            insert_at -= 1
        block = ["\n", *block]
    new = "".join(out[:insert_at] + block + out[insert_at:])
    # Everything except the two keys must be unchanged.
    old_data, new_data = tomllib.loads(text), tomllib.loads(new)
    for key in ("wheels", "platforms"):
        old_data.pop(key, None)
    if new_data.pop("wheels") != wheels or new_data.pop("platforms") != platforms or new_data != old_data:
        raise BuildError("internal error: rewriting the manifest would change other keys")
    return new


def write_manifest(wheels: list[Wheel]) -> None:
    rel = [f"./wheels/{w.filename}" for w in sorted(wheels, key=lambda w: w.filename)]
    text = MANIFEST.read_text(encoding="utf-8")
    new = render_manifest(text, rel, list(PLATFORMS))
    if new != text:
        MANIFEST.write_text(new, encoding="utf-8")
        log(f"updated {MANIFEST.relative_to(REPO)}: {len(rel)} wheels, platforms {list(PLATFORMS)}")
    else:
        log(f"{MANIFEST.relative_to(REPO)} already lists these {len(rel)} wheels")


# -----------------------------------------------------------------------------
# Build and validate

def run_cli(tools: BpyTools, *args: str) -> str:
    cmd = [str(tools.python), str(tools.cli), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"blender_ext.py {' '.join(args)} failed (exit {proc.returncode}):\n{output}")
    return output


def expected_zip_wheels(manifest_wheels: list[str], platform: str) -> set[str]:
    targets = [t for t in TARGETS if t.platform == platform]
    names = set()
    for rel in manifest_wheels:
        w = Wheel(Path(rel))
        if w.is_pure or any(w.supports(t) for t in targets):
            names.add(rel.removeprefix("./"))
    return names


def check_zip(path: Path, platform: str, manifest_wheels: list[str]) -> list[str]:
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        bad = zf.testzip()
    errors = []
    if bad is not None:
        errors.append(f"corrupt member {bad}")
    if "__init__.py" not in names or "blender_manifest.toml" not in names:
        errors.append("missing __init__.py or blender_manifest.toml at the zip root")
    errors += [f"must not be packaged: {n}" for n in names
               if FORBIDDEN_TOP_LEVEL.match(n) or n.endswith((".pyc", ".pyo")) or "/__pycache__/" in n]
    zipped_wheels = {n for n in names if n.endswith(".whl")}
    expected = expected_zip_wheels(manifest_wheels, platform)
    if zipped_wheels != expected:
        errors.append(f"wheels differ from the manifest: extra {sorted(zipped_wheels - expected)}, "
                      f"missing {sorted(expected - zipped_wheels)}")
    return errors


def build(tools: BpyTools, output_dir: Path) -> list[Path]:
    manifest = tomllib.loads(MANIFEST.read_text(encoding="utf-8"))
    wheels = manifest.get("wheels", [])
    missing = [w for w in wheels if not (REPO / w).is_file()]
    if missing:
        raise BuildError("manifest wheels missing on disk (run without --offline to download them):\n  "
                         + "\n  ".join(missing))

    log(f"validate {REPO} ...")
    log(run_cli(tools, "validate", str(REPO), "--valid-tags", str(tools.tags)))

    output_dir.mkdir(parents=True, exist_ok=True)
    platforms = manifest.get("platforms", [])
    zips = [output_dir / "{}-{}-{}.zip".format(manifest["id"], manifest["version"], p.replace("-", "_"))
            for p in platforms]
    for z in zips:
        z.unlink(missing_ok=True)
    log(f"build --split-platforms -> {output_dir} ...")
    log(run_cli(tools, "build", "--source-dir", str(REPO), "--output-dir", str(output_dir),
                "--split-platforms", "--valid-tags", str(tools.tags)))

    failures = []
    for z, platform in zip(zips, platforms):
        if not z.is_file():
            failures.append(f"{z.name}: not produced")
            continue
        try:
            log(run_cli(tools, "validate", str(z), "--valid-tags", str(tools.tags)))
        except BuildError as ex:
            failures.append(str(ex))
        failures += [f"{z.name}: {e}" for e in check_zip(z, platform, wheels)]
    if failures:
        raise BuildError("\n".join(failures))

    log("")
    log("built packages:")
    for z in zips:
        with zipfile.ZipFile(z) as zf:
            n_files = len(zf.namelist())
            n_wheels = sum(n.endswith(".whl") for n in zf.namelist())
        size = z.stat().st_size
        log(f"  {z.relative_to(REPO) if z.is_relative_to(REPO) else z}  {size:>11,d} bytes"
            f"  ({size / 2**20:.1f} MiB, {n_files} files, {n_wheels} wheels)")
    return zips


# -----------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--venv", help=f"virtual environment with the bpy wheel (default: {DEFAULT_VENV_NAME} "
                                       "in the repository, or next to it)")
    parser.add_argument("--offline", action="store_true",
                        help="do not download; every locked wheel must be in wheels/ with its sha256")
    parser.add_argument("--refresh-lock", action="store_true",
                        help="resolve the newest wheels that fit every target and rewrite the lock file")
    parser.add_argument("--lock", default=str(LOCK), help="the lock file (default: tools/extension-wheels.lock)")
    parser.add_argument("--find-links", default=None,
                        help="download from this folder of wheels instead of an index (no network)")
    parser.add_argument("--no-build", action="store_true", help="only fetch the locked wheels and update the manifest")
    parser.add_argument("--output-dir", default=str(REPO / "dist"), help="where the zips go (default: dist/)")
    parser.add_argument("--index-url", default=None,
                        help=f"package index for pip download (default: {DEFAULT_INDEX_URL})")
    parser.add_argument("--use-pip-config", action="store_true",
                        help="keep the local pip configuration (extra indexes, find-links); by default pip "
                             "downloads from the index only")
    parser.add_argument("--jobs", type=int, default=6, help="parallel pip downloads while resolving (--refresh-lock; default: 6)")
    args = parser.parse_args(argv)

    started = time.monotonic()
    try:
        venv = find_venv(args.venv)
        tools = find_bpy_tools(venv)
        if not import_packaging():
            if Path(sys.executable).resolve() == tools.python.resolve():
                raise BuildError("the 'packaging' module is not importable (install it or pip)")
            log(f"'packaging' not importable here, re-running with {tools.python}")
            return subprocess.call([str(tools.python), __file__, *(sys.argv[1:] if argv is None else argv)])
        log(f"extension CLI: {tools.cli} (bpy {tools.bpy_version})")

        if args.offline and args.refresh_lock:
            raise BuildError("--refresh-lock needs the package index: drop --offline")
        lock = Path(args.lock).resolve()
        index_url = args.index_url or (None if args.use_pip_config else DEFAULT_INDEX_URL)
        find_links = Path(args.find_links).resolve() if args.find_links else None
        with tempfile.TemporaryDirectory(prefix="sph-wheels-") as tmp:
            dl = None if args.offline else Downloader(tools.python, Path(tmp), index_url, not args.use_pip_config,
                                                      max(1, args.jobs), find_links)
            if args.refresh_lock:
                chosen = resolve(dl)
                install_wheels(chosen)
                lock.write_text(render_lock(chosen), encoding="utf-8")
                log(f"wrote {lock}: {sum(len(c.wheels) for c in chosen.values())} target wheels of "
                    f"{len(chosen)} packages")
            wheels = locked_wheels(lock, WHEELS_DIR, dl)
            log(f"{len(wheels)} locked wheels, sha256 verified" + (f" ({dl.calls} pip download calls)" if dl else ""))
        wheels = check_wheel_set(wheels)
        for w in wheels:
            log(f"  wheels/{w.filename}  ({w.path.stat().st_size:,d} bytes)")
        write_manifest(wheels)

        if not args.no_build:
            build(tools, Path(args.output_dir).resolve())
    except BuildError as ex:
        print(f"ERROR: {ex}", file=sys.stderr, flush=True)
        return 1
    log(f"done in {time.monotonic() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
