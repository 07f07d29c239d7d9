"""The extension builds, validates and installs with Blender's own tools (PyPI bpy).

The real wheels are ~300 MB (``make extension`` downloads them); here every wheel the
manifest lists is replaced by an empty zip of the same name, which exercises the
manifest, the per-platform split and the ``[build]`` excludes in a few seconds.  The
install check uses a zip built without wheels (placeholders cannot be installed).
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_SKIP = {".venv", ".git", "build", "out", "dist", "wheels", "__pycache__", ".pytest_cache", ".hypothesis"}


def _stage(dst: Path) -> Path:
    def ignore(folder, names):
        return [n for n in names if n in _SKIP or n.endswith(".egg-info")
                or (Path(folder) == ROOT / "sample_scenes" and (Path(folder) / n).is_dir()
                    and n != "__pycache__")]
    shutil.copytree(ROOT, dst, ignore=ignore, symlinks=True)
    return dst


@pytest.fixture(scope="module")
def builder():
    import build_extension

    return build_extension


@pytest.fixture(scope="module")
def manifest():
    with open(ROOT / "blender_manifest.toml", "rb") as f:
        return tomllib.load(f)


# The wheel platform tags per Blender platform (scipy's; opencv's macOS ones are 13_0).
PLATFORM_TAGS = {"linux-x64": "manylinux_2_17_x86_64.manylinux2014_x86_64", "windows-x64": "win_amd64",
                 "macos-arm64": "macosx_12_0_arm64", "macos-x64": "macosx_10_13_x86_64"}
CV2_TAGS = dict(PLATFORM_TAGS, **{"macos-arm64": "macosx_13_0_arm64", "macos-x64": "macosx_13_0_x86_64"})


def test_manifest_declares_wheels_for_every_platform(builder, manifest):
    # Blender 4.2 .. 5.2 (the maximum is exclusive): Python 3.11 (4.2 to 5.0) and 3.13 (5.1, 5.2)
    assert (manifest["blender_version_min"], manifest["blender_version_max"]) == ("4.2.0", "5.3.0")
    assert builder.blender_pythons(manifest) == ["3.11", "3.13"]
    assert manifest["platforms"] == ["linux-x64", "windows-x64", "macos-arm64", "macos-x64"]
    by_platform = builder.check_wheels(manifest)
    assert set(by_platform) == set(manifest["platforms"])
    for plat, wheels in by_platform.items():
        tag = PLATFORM_TAGS[plat]
        # one scipy per Python (cp311 and cp313 are not ABI compatible) ...
        assert wheels["scipy"] == {"3.11": f"./wheels/scipy-1.15.3-cp311-cp311-{tag}.whl",
                                   "3.13": f"./wheels/scipy-1.15.3-cp313-cp313-{tag}.whl"}, plat
        # ... and one abi3 opencv 4.11 (installs with numpy 1.26, runs with 1.26 and 2.x) for both
        cv2 = f"./wheels/opencv_python_headless-4.11.0.86-cp37-abi3-{CV2_TAGS[plat]}.whl"
        assert wheels["opencv_python_headless"] == {"3.11": cv2, "3.13": cv2}, plat
        assert set(wheels) == {"scipy", "opencv_python_headless"}, plat
    assert len(manifest["wheels"]) == len(set(manifest["wheels"])) == 12
    assert not any("numpy" in w for w in manifest["wheels"])
    assert len(manifest["tagline"]) <= 64 and not manifest["tagline"][-1] in ".!?,;:"


def test_blender_picks_the_wheels_of_its_python(builder, manifest):
    """Blender's installer (this bpy's bl_pkg) unpacks this Python's scipy and the abi3 cv2."""
    import bpy  # noqa: F401  (puts Blender's addons_core, and so bl_pkg, on sys.path)
    from bl_pkg import bl_extension_ops

    if builder.this_platform() not in manifest["platforms"]:
        pytest.skip(f"no wheels for {builder.this_platform()}")
    py = "%d%d" % sys.version_info[:2]
    assert py in ("311", "313")
    tag = PLATFORM_TAGS[builder.this_platform()]
    picked = bl_extension_ops._extensions_wheel_filter_for_this_system(manifest["wheels"])
    assert sorted(picked) == [f"./wheels/opencv_python_headless-4.11.0.86-cp37-abi3-{CV2_TAGS[builder.this_platform()]}.whl",
                              f"./wheels/scipy-1.15.3-cp{py}-cp{py}-{tag}.whl"]


def test_wheel_checks_catch_mistakes(builder, manifest):
    bad = dict(manifest, wheels=manifest["wheels"] + ["./wheels/numpy-1.26.4-cp311-cp311-win_amd64.whl"])
    with pytest.raises(builder.BuildError, match="numpy"):
        builder.check_wheels(bad)
    lacking = dict(manifest, wheels=[w for w in manifest["wheels"] if "win_amd64" not in w or "scipy" not in w])
    with pytest.raises(builder.BuildError, match="windows-x64: scipy for Python 3.11; windows-x64: scipy for Python 3.13$"):
        builder.check_wheels(lacking)
    no313 = dict(manifest, wheels=[w for w in manifest["wheels"] if "cp313-cp313-macosx_12_0_arm64" not in w])
    with pytest.raises(builder.BuildError, match="lacks wheels for macos-arm64: scipy for Python 3.13$"):
        builder.check_wheels(no313)
    # up to Blender 5.0 only Python 3.11 is needed: then a cp313 wheel serves nothing
    assert set(builder.check_wheels(dict(no313, wheels=[w for w in manifest["wheels"] if "cp313" not in w],
                                          blender_version_max="5.1.0"))["linux-x64"]["scipy"]) == {"3.11"}
    with pytest.raises(builder.BuildError, match=r"cp313-cp313-manylinux_2_17_x86_64.manylinux2014_x86_64.whl: "
                                                 r"serves none of the Pythons \['3.11'\] of Blender 4.2.0 .. 5.1.0"):
        builder.check_wheels(dict(manifest, blender_version_max="5.1.0"))
    twice = dict(manifest, wheels=manifest["wheels"] + ["./wheels/scipy-1.14.1-cp313-cp313-win_amd64.whl"])
    with pytest.raises(builder.BuildError, match="windows-x64: two scipy wheels for Python 3.13"):
        builder.check_wheels(twice)
    with pytest.raises(builder.BuildError, match="Python is unknown"):
        builder.check_wheels(dict(manifest, blender_version_max="5.4.0"))
    with pytest.raises(builder.BuildError, match="blender_version_max is needed"):
        builder.check_wheels({k: v for k, v in manifest.items() if k != "blender_version_max"})
    stray = dict(manifest, platforms=["linux-x64"])
    with pytest.raises(builder.BuildError, match="not in the manifest's platforms"):
        builder.check_wheels(stray)


def test_split_build_and_validate(builder, manifest, tmp_path):
    src = _stage(tmp_path / "src")
    for w in manifest["wheels"]:
        p = src / w
        p.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(p, "w"):
            pass
    zips = builder.build(src, tmp_path / "dist")           # builds and validates each zip
    plats = {re.search(r"-(\w+?)\.zip$", z.name).group(1) for z in zips}
    assert plats == {p.replace("-", "_") for p in manifest["platforms"]}
    by_platform = builder.check_wheels(manifest)
    for z in zips:
        names = set(zipfile.ZipFile(z).namelist())
        plat = next(p for p in manifest["platforms"] if z.name.endswith(p.replace("-", "_") + ".zip"))
        wheels = {n for n in names if n.startswith("wheels/")}
        assert wheels == {w[2:] for by_py in by_platform[plat].values() for w in by_py.values()}, z.name
        assert len(wheels) == 3, z.name                 # scipy cp311 and cp313, one abi3 cv2
        for needed in ("__init__.py", "blender_manifest.toml", "addon/__init__.py", "addon/operators.py",
                       "core/animation/blender_convert.py", "core/model/body_model.py", "mocap.toml"):
            assert needed in names, (z.name, needed)
        for n in names:
            assert not n.startswith(("tests/", "benchmarks/", "build/", "out/", ".")), n
            assert "__pycache__" not in n and not n.endswith(".pyc"), n
        assert "build_extension.py" not in names and "Makefile" not in names


INSTALL = r"""
import sys, bpy, addon_utils
res = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
assert res == {'FINISHED'}, res
mod = "bl_ext.user_default.markerless_mocap"
assert addon_utils.check(mod)[1], "not enabled"
assert bpy.ops.mocap.bake.get_rna_type().name == "Bake"
assert hasattr(bpy.context.scene, "mocap")
bpy.ops.wm.read_homefile(use_empty=True)
assert bpy.ops.mocap.build_model() == {'FINISHED'}
print("OK", len(bpy.context.scene.mocap.armature.data.bones))
"""


def test_zip_installs_into_a_fresh_profile(builder, tmp_path):
    src = _stage(tmp_path / "src")
    text = (src / "blender_manifest.toml").read_text()
    text = re.sub(r"(?ms)^wheels = \[.*?^\]\n", "", text)          # no bundled wheels here
    text = re.sub(r"(?m)^platforms = .*\n", "", text)
    (src / "blender_manifest.toml").write_text(text)
    ext_py, tags = builder.blender_ext_paths()
    out = tmp_path / "dist"
    out.mkdir()
    builder.run_blender_ext(["build", "--source-dir", str(src), "--output-dir", str(out), f"--valid-tags={tags}"])
    (zip_path,) = out.glob("*.zip")
    builder.run_blender_ext(["validate", str(zip_path)])
    home = tmp_path / "home"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(home / "blender"), XDG_CACHE_HOME=str(home / "cache"),
               HOME=str(home))
    proc = subprocess.run([sys.executable, "-c", INSTALL, str(zip_path)], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "OK 15" in proc.stdout
    assert (home / "blender" / "extensions" / "user_default" / "markerless_mocap" / "addon").is_dir()
