"""Install a built extension zip into a throw-away Blender user folder the way Blender's
"Install from Disk" does, enable it, and render the demo with it.

    python3 tools/build_extension.py
    .venv313/bin/python tools/check_zip_install.py dist/sph_stochastic-<version>-linux_x64.zip

Prints where the bundled wheels were unpacked and the render summary; exits non-zero when the
install, the enabling or the render fails. (Run by hand: it needs the built zip, and building
it downloads wheels.)
"""
import os
import sys
import tempfile

if len(sys.argv) != 2 or not os.path.isfile(sys.argv[1]):
    sys.exit(__doc__)
zip_path = os.path.abspath(sys.argv[1])
root = tempfile.mkdtemp(prefix="sph-zip-install-")
os.environ["BLENDER_USER_RESOURCES"] = root
os.makedirs(os.path.join(root, "extensions", "user_default"))

import bpy  # noqa: E402

bpy.ops.extensions.repo_refresh_all()
if bpy.ops.extensions.package_install_files(repo="user_default", filepath=zip_path,
                                            enable_on_install=True) != {"FINISHED"}:
    sys.exit(f"installing {zip_path} failed")
if "bl_ext.user_default.sph_stochastic" not in sys.modules:
    sys.exit("the extension was installed but not enabled")
site = [d for d, _, _ in os.walk(os.path.join(root, "extensions")) if d.endswith("site-packages")]
print("bundled wheels unpacked into:", site[0] if site else "(none)")
print("packages:", ", ".join(sorted(n for n in os.listdir(site[0]) if not n.endswith(".dist-info"))) if site else "")
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.sph.add_demo_dataset(count=5000)
scene = bpy.context.scene
scene.render.engine = "SPH_STOCHASTIC"
scene.render.resolution_x, scene.render.resolution_y = 64, 48
scene.render.filepath = os.path.join(root, "render.png")
bpy.ops.render.render(write_still=True)
if not os.path.exists(scene.render.filepath):
    sys.exit("the render wrote no image")
print("rendered", scene.render.filepath)
