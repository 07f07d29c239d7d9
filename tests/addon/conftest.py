"""Add-on tests with the PyPI ``bpy`` module.

The extension is loaded the way Blender loads it: a development extension repository
whose folder holds a symlink named after the manifest ``id`` pointing at the source
tree, enabled as ``bl_ext.mocap_dev.markerless_mocap``.  The add-on's own copy of
``core`` is therefore ``bl_ext.mocap_dev.markerless_mocap.core``; tests build their
inputs with those modules (the ``ext`` fixture), never with ``mocap.core``, so that the
classes the add-on checks are the classes it defined.

Each test that needs a clean scene takes the ``scene`` fixture, which resets Blender
with ``read_homefile(use_empty=True)`` (the add-on stays registered).
"""
from __future__ import annotations

import importlib
import os
import sys
import types
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
EXT_ID = "markerless_mocap"
REPO = "mocap_dev"
PKG = f"bl_ext.{REPO}.{EXT_ID}"


class Ext(types.SimpleNamespace):
    """The enabled extension's modules (``ext.camera``, ``ext.mod("core.io.camera")``) and
    ``drain`` (the extension's own) and :func:`smooth_motion`."""

    def mod(self, name: str):
        return importlib.import_module(f"{PKG}.{name}")


def _bpy_breaks_at_exit() -> bool:
    """The PyPI bpy module before 5.0 breaks at process exit, in C++ static destructors:
    4.2 crashes (signal 11 in ``bpy_class_free`` after Python has finalized) once a glTF
    export has run, 4.5 hangs (a GPU worker's global state) once the GPU has rendered."""
    bpy = sys.modules.get("bpy")
    return bpy is not None and not bpy.app.binary_path and bpy.app.version < (5, 0, 0)


def pytest_sessionfinish(session, exitstatus):
    session.config._mocap_exitstatus = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    # After pytest has reported everything: exit with its status, skipping that teardown.
    if _bpy_breaks_at_exit() and hasattr(config, "_mocap_exitstatus"):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(config._mocap_exitstatus)


@pytest.fixture(scope="session")
def ext(tmp_path_factory):
    import bpy
    import addon_utils  # importable once bpy has set up Blender's module paths

    repo_dir = tmp_path_factory.mktemp("ext_repo")
    (repo_dir / EXT_ID).symlink_to(ROOT, target_is_directory=True)
    prefs = bpy.context.preferences
    repo = prefs.extensions.repos.new(name=REPO, module=REPO, custom_directory=str(repo_dir),
                                      source='USER')
    errors = []
    mod = addon_utils.enable(PKG, default_set=True, handle_error=errors.append)
    if mod is None or errors:
        raise RuntimeError(f"could not enable {PKG}: {errors}")
    e = Ext(pkg=PKG, smooth_motion=smooth_motion)
    for name, module in (("camera", "io.camera"), ("calibration", "io.calibration"), ("take", "io.take"),
                         ("body_model", "model.body_model"), ("anthropometry", "model.anthropometry"),
                         ("poses", "model.poses"), ("render", "model.render"),
                         ("blender_convert", "animation.blender_convert"), ("errors", "errors")):
        setattr(e, name, e.mod(f"core.{module}"))
    for name in ("rig_import", "armature", "bake", "export", "headless"):
        setattr(e, name, e.mod(f"addon.{name}"))
    e.drain = e.headless.drain  # the extension's own step-generator driver
    yield e
    addon_utils.disable(PKG, default_set=True)
    prefs.extensions.repos.remove(repo)


@pytest.fixture
def scene(ext):
    import gc

    import bpy

    gc.collect()       # the last test's wrappers, while their data exists (as addon.headless does)
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def smooth_motion(n_frames: int, seed: int = 0, spin: float = 0.0):
    """(F, 3) root translations and (F, 15, 3) rotation vectors of a smooth motion.

    Every joint swings sinusoidally (up to ~0.9 rad) with its own phase; the trunk
    turns by ``spin`` radians over the take and the pelvis walks 1 m along -Y.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / 30.0
    amp = rng.uniform(0.2, 0.9, (15, 3))
    freq = rng.uniform(0.3, 1.2, (15, 3))
    phase = rng.uniform(0, 2 * np.pi, (15, 3))
    rv = amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    rv[:, 0] *= 0.3
    rv[:, 0, 2] += spin * t / max(t[-1], 1e-9)
    rv[:, 0, 2] = np.angle(np.exp(1j * rv[:, 0, 2]))            # wrapped, as a tracker gives
    tr = np.stack([0.1 * np.sin(t), -t / max(t[-1], 1e-9), 0.95 + 0.03 * np.sin(4 * t)], axis=1)
    return tr, rv
