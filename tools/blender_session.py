"""Install the checkout into a throw-away Blender user folder, the way Blender installs an
extension for a user, and enable it. Used by the demo script and the Blender-side tests.

Call ``prepare_user_resources()`` *before* importing bpy (it sets BLENDER_USER_RESOURCES),
then ``enable_extension()`` after.
"""
import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXTENSION_ID = "sph_stochastic"
ADDON = f"bl_ext.user_default.{EXTENSION_ID}"


def prepare_user_resources() -> Path:
    """A fresh BLENDER_USER_RESOURCES with this checkout linked as a user extension."""
    if "bpy" in __import__("sys").modules:
        raise RuntimeError("prepare_user_resources() must run before bpy is imported")
    root = Path(tempfile.mkdtemp(prefix="sph-blender-user-"))
    os.environ["BLENDER_USER_RESOURCES"] = str(root)
    repo = root / "extensions" / "user_default"
    repo.mkdir(parents=True)
    (repo / EXTENSION_ID).symlink_to(ROOT)
    # the online repository's folder, empty: without it the refresh printed a warning that
    # extensions.blender.org has no such folder (nothing is downloaded either way)
    (root / "extensions" / "blender_org").mkdir()
    return root


def enable_extension():
    import addon_utils
    import bpy
    bpy.ops.extensions.repo_refresh_all()
    module = addon_utils.enable(ADDON, default_set=True, handle_error=None)
    if module is None:
        raise RuntimeError(f"the extension {ADDON} could not be enabled")
    return module
