"""Synthetic takes with ground truth: a known body, known motion, rendered cameras.

The paper evaluates on real 8-16 camera captures; we also need takes whose every joint is
known, to measure each stage.  :func:`make_take` writes a take folder in the project's
format (calibration.toml, images/<camera>/NNNNNN.png, background/<camera>.png plates,
take.toml) plus ``ground_truth/`` (joints.csv, model.json, poses.json and
labels/<camera>/NNNNNN.png: the body segment seen at each pixel, 0 = background,
k = segment k-1).

Two bodies: the model family itself (tapered super-quadrics, Section 2.1), and
``"capsules"``, a body outside it (rounded-box limbs with a squarer cross-section and a
loose, flared shirt over the hips), so that benchmarks also show what happens when the
model cannot fit exactly.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from .body_model import SEGMENTS, BodyModel, Pose
from .anthropometry import default_model
from ..io.camera import Camera, Rig, look_at
from ..errors import MocapError
from ..io.joints import write_joints_csv
from .render import rasterize, shade, soft_shadow, textured_background

__all__ = ["SYNTHETIC_HEEL_FRACTION", "TakeSpec", "ring_rig", "motion", "body_mesh", "render_frame", "make_take",
           "make_take_iter", "synthetic_body"]

#: The synthetic bodies' heel (:func:`mocap.core.model.anthropometry.default_model`): none.
#: The sample take and the fast tests' scenes (their frames, poses and thresholds) were
#: made with this family; the average body that acquisition starts from has a heel.
SYNTHETIC_HEEL_FRACTION = 0.0


def synthetic_body(stature_m: float = 1.75, build: float = 1.0):
    """The body of a synthetic take: :func:`default_model` of the synthetic family."""
    return default_model(stature_m, build, heel_fraction=SYNTHETIC_HEEL_FRACTION)


@dataclass(frozen=True)
class TakeSpec:
    """What a synthetic take holds (defaults: the default sample take)."""

    n_cameras: int = 8
    size: tuple[int, int] = (648, 484)
    frames: int = 90
    fps: float = 30.0
    stature_m: float = 1.75
    build: float = 1.0
    body: str = "superquadric"  # or "capsules"
    motion: str = "exercise"  # exercise | walk | arms | bend | rom (limbs apart, turning)
    seed: int = 0
    colour: bool = True
    plates: bool = True
    shadows: bool = True
    noise_sigma: float = 2.0  # sensor noise, grey levels
    brightness_jitter: float = 0.03  # global gain changes between frames (fraction)
    distortion: bool = True  # small radial lens distortion on every camera

    def __post_init__(self):
        if not 1 <= self.n_cameras <= 64:
            raise MocapError(f"a synthetic take needs 1-64 cameras, got {self.n_cameras}")
        if self.frames < 1 or not self.fps > 0:
            raise MocapError(f"frames must be >= 1 and fps > 0 (got {self.frames}, {self.fps})")
        if self.body not in ("superquadric", "capsules"):
            raise MocapError(f"body must be 'superquadric' or 'capsules', got {self.body!r}")
        if self.motion not in MOTIONS:
            raise MocapError(f"motion must be one of {', '.join(MOTIONS)}, got {self.motion!r}")
        if not 1.2 <= self.stature_m <= 2.3:
            raise MocapError(f"stature {self.stature_m} m is outside 1.2-2.3 m")


# ------------------------------------------------------------------------- cameras
def ring_rig(n_cameras: int = 8, size=(648, 484), radius_m: float = 3.6, target=(0.0, 0.0, 0.95),
             heights_m=(1.3, 2.5), fov_x_deg: float = 56.0, distortion: bool = True,
             seed: int = 0) -> Rig:
    """Cameras evenly spaced on a circle around the capture area, alternating heights,
    all looking at ``target`` (metres, Z up), with a little radial distortion."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n_cameras):
        a = 2 * math.pi * i / n_cameras + 0.15
        eye = (radius_m * math.cos(a), radius_m * math.sin(a), heights_m[i % len(heights_m)])
        dist = (rng.uniform(-0.06, -0.02), rng.uniform(0.0, 0.02), 0.0, 0.0) if distortion else ()
        cams.append(look_at(f"cam{i + 1:02d}", eye, target, size=size, fov_x_deg=fov_x_deg, dist=dist))
    return Rig(tuple(cams))


# -------------------------------------------------------------------------- motion
def _rot(axis: str, deg: float) -> Rotation:
    return Rotation.from_euler(axis, deg, degrees=True)


def _sine(t, lo, hi, freq, phase):
    return lo + (hi - lo) * 0.5 * (1 + np.sin(2 * np.pi * freq * t + phase))


def _anatomical(kind: str, t: float, rng_phase: np.ndarray) -> tuple[dict, np.ndarray, float]:
    """Body-frame rotations (x = subject's left, y = back, z = up) per segment at time t.

    Returns ({segment: Rotation in the parent's frame, expressed on body axes at rest},
    root (x, y) metres, root yaw degrees).
    """
    ph = rng_phase
    R = {}
    if kind == "walk":
        f = 0.9  # strides per second
        w = 2 * np.pi * f * t
        hip = 25 * np.sin(w)
        R["trunk"] = _rot("x", 4 + 2 * np.sin(2 * w))
        R["neck"] = _rot("x", 5)
        R["head"] = _rot("x", 3 * np.sin(w))
        for side, s in (("r", 1), ("l", -1)):
            phase = 0 if side == "r" else np.pi
            hip = 25 * np.sin(w + phase)
            knee = 5 + 55 * max(0.0, np.sin(w + phase - 1.2)) ** 2
            R[f"{side}_thigh"] = _rot("x", -hip) * _rot("y", s * 3)
            R[f"{side}_shank"] = _rot("x", knee)
            R[f"{side}_foot"] = _rot("x", 10 * np.sin(w + phase - 0.5))
            down = 78
            R[f"{side}_upper_arm"] = _rot("x", 22 * np.sin(w + phase + np.pi)) * _rot("y", -s * down)
            R[f"{side}_forearm"] = _rot("z", s * (20 + 15 * np.sin(w + phase + np.pi)))
            R[f"{side}_hand"] = _rot("z", s * 5)
        radius, speed = 0.8, 0.7  # a circle of 0.8 m at 0.7 m/s
        ang = speed * t / radius
        xy = np.array([radius * np.cos(ang), radius * np.sin(ang)])
        yaw = math.degrees(ang)  # facing -Y at ang = 0: the tangent of the circle
        return R, xy, yaw
    if kind == "rom":
        # range of motion with the limbs held apart (a calibration start, as real capture
        # sessions begin): arms between the T-pose and 55 deg down, elbows and knees
        # bending, legs apart, a slow turn on the spot
        R["trunk"] = _rot("x", _sine(t, 0, 12, 0.13, ph[0])) * _rot("y", 5 * np.sin(0.9 * t + ph[1]))
        R["neck"] = _rot("z", 20 * np.sin(0.7 * t + ph[2])) * _rot("x", _sine(t, -5, 15, 0.23, ph[3]))
        R["head"] = _rot("x", 8 * np.sin(1.1 * t + ph[4]))
        for k, (side, s) in enumerate((("r", 1), ("l", -1))):
            o = 6 + 10 * k
            down = _sine(t, 15, 55, 0.21, ph[o])
            fwd = _sine(t, -10, 45, 0.17, ph[o + 1])
            R[f"{side}_upper_arm"] = (_rot("z", s * fwd) * _rot("y", -s * down)
                                      * _rot("x", s * 20 * np.sin(0.6 * t + ph[o + 2])))
            R[f"{side}_forearm"] = _rot("z", s * _sine(t, 5, 85, 0.29, ph[o + 3]))
            R[f"{side}_hand"] = _rot("z", s * 15 * np.sin(1.3 * t + ph[o + 4]))
            R[f"{side}_thigh"] = (_rot("x", -_sine(t, -10, 35, 0.19, ph[o + 6]))
                                  * _rot("y", s * _sine(t, 10, 24, 0.15, ph[o + 7]))
                                  * _rot("z", s * 10 * np.sin(0.5 * t + ph[o + 8])))
            R[f"{side}_shank"] = _rot("x", _sine(t, 5, 60, 0.23, ph[o + 9]))
            R[f"{side}_foot"] = _rot("x", 10 * np.sin(1.2 * t + ph[o + 2] + 1.0))
        xy = np.array([0.15 * np.sin(2 * np.pi * 0.05 * t + ph[30]), 0.15 * np.sin(2 * np.pi * 0.04 * t + ph[31])])
        yaw = 40.0 * t + math.degrees(ph[32])
        return R, xy, yaw
    # exercise / arms / bend: a sum of slow sines per degree of freedom, phases from rng
    arms = 1.4 if kind == "arms" else 1.0
    bend = 1.0 if kind == "bend" else 0.0
    R["trunk"] = _rot("z", 0) * _rot("x", _sine(t, 0, 12 + 35 * bend, 0.23, ph[0])) * _rot("y", 8 * np.sin(1.3 * t + ph[1]))
    R["neck"] = _rot("z", 25 * np.sin(0.9 * t + ph[2])) * _rot("x", _sine(t, -5, 20, 0.31, ph[3]))
    R["head"] = _rot("x", 15 * np.sin(1.7 * t + ph[4])) * _rot("y", 10 * np.sin(1.1 * t + ph[5]))
    for k, (side, s) in enumerate((("r", 1), ("l", -1))):
        o = 6 + 10 * k
        down = _sine(t, 20, 75, 0.27 * arms, ph[o])  # 0 = T-pose, 90 = arm at the side
        flex = _sine(t, -15, 60 * arms, 0.19 * arms, ph[o + 1])
        R[f"{side}_upper_arm"] = _rot("x", -flex) * _rot("y", -s * down) * _rot("x", s * 25 * np.sin(0.8 * t + ph[o + 2]))
        R[f"{side}_forearm"] = _rot("z", s * _sine(t, 10, 115, 0.35 * arms, ph[o + 3]))
        R[f"{side}_hand"] = _rot("z", s * 25 * np.sin(1.9 * t + ph[o + 4])) * _rot("y", 15 * np.sin(1.3 * t + ph[o + 5]))
        R[f"{side}_thigh"] = (_rot("x", -_sine(t, -10, 45 + 40 * bend, 0.21, ph[o + 6]))
                              * _rot("y", s * _sine(t, 0, 18, 0.17, ph[o + 7])) * _rot("z", s * 12 * np.sin(0.7 * t + ph[o + 8])))
        R[f"{side}_shank"] = _rot("x", _sine(t, 5, 75 + 30 * bend, 0.25, ph[o + 9]))
        R[f"{side}_foot"] = _rot("x", 18 * np.sin(1.5 * t + ph[o + 2] + 1.0)) * _rot("z", 8 * np.sin(t + ph[o + 5]))
    xy = np.array([0.3 * np.sin(2 * np.pi * 0.11 * t + ph[30]), 0.25 * np.sin(2 * np.pi * 0.09 * t + ph[31])])
    yaw = 35 * np.sin(2 * np.pi * 0.07 * t + ph[32])
    return R, xy, yaw


MOTIONS = ("exercise", "walk", "arms", "bend", "rom")


def motion(model: BodyModel, n_frames: int, fps: float, kind: str = "exercise", seed: int = 0) -> list[Pose]:
    """Poses for ``n_frames`` frames of a smooth motion that moves every joint.

    Each joint's motion is written as rotations about the body's axes at rest (anatomical
    flexion, abduction, twist) and converted into the model's local rotation vectors.  The
    feet are kept nearly level and the root is lowered or raised every frame so that the
    body's lowest surface point touches the floor (z = 0).
    """
    if kind not in MOTIONS:
        raise MocapError(f"unknown motion {kind!r}; choose one of {', '.join(MOTIONS)}")
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * np.pi, 40)
    names = [s.name for s in model.segments]
    standing = model.standing_pose()
    R0 = model.forward_kinematics(standing)[:, :3, :3]
    pelvis_h = float(standing.root_translation[2])
    feet = [names.index(n) for n in ("r_foot", "l_foot")]
    up = np.array([0.0, 0.0, 1.0])
    poses = []
    for f in range(n_frames):
        t = f / fps
        body_rots, xy, yaw = _anatomical(kind, t, phases)
        rotvecs = np.zeros((len(names), 3))
        for i, n in enumerate(names):
            rot = body_rots.get(n)
            if n == "trunk":
                rot = _rot("z", yaw) * (rot if rot is not None else Rotation.identity())
            if rot is None:
                continue
            # a rotation w on body axes at rest is R0^T w in the segment's local frame
            rotvecs[i] = R0[i].T @ rot.as_rotvec()
        T = model.forward_kinematics(Pose(np.array([xy[0], xy[1], pelvis_h]), rotvecs))
        # feet stay nearly level, heading where the body heads, pitched by the motion's
        # ankle angle: whatever the hips and knees do, the soles stay on the floor
        for i in feet:
            pitch = body_rots[names[i]].as_euler("xyz", degrees=True)[0] if names[i] in body_rots else 0.0
            want = (_rot("z", yaw) * _rot("x", float(np.clip(pitch, -12, 12)))).as_matrix() @ R0[i]
            parent = T[model.segments[i].parent, :3, :3] @ model.segments[i].rest
            rotvecs[i] = Rotation.from_matrix(parent.T @ want).as_rotvec()
        T = model.forward_kinematics(Pose(np.array([xy[0], xy[1], pelvis_h]), rotvecs))
        lowest = min(T[i, 2, 3] - seg.shape.support(-(T[i, :3, :3].T @ up))
                     for i, seg in enumerate(model.segments))
        poses.append(Pose(np.array([xy[0], xy[1], pelvis_h - lowest]), rotvecs))
    return poses


# --------------------------------------------------------------------------- bodies
def _rounded_box_mesh(length: float, rx: float, ry: float, n_around: int = 20, n_along: int = 12,
                      exponent: float = 4.0, flare: float = 0.0):
    """A closed capsule-like tube along local z in [0, length] with a superellipse
    cross-section (|x/rx|^e + |y/ry|^e = 1, e = 4: a rounded box) and hemispherical-ish
    ends; ``flare`` widens the bottom (a loose shirt).  Outward CCW faces."""
    cap = min(rx, ry, length / 2) * 0.9
    zs = np.concatenate([
        cap * (1 - np.cos(np.linspace(0, np.pi / 2, 4)[1:])),  # bottom cap rows
        np.linspace(cap, length - cap, n_along)[1:-1],
        length - cap * (1 - np.cos(np.linspace(np.pi / 2, 0, 4)[:-1])),
    ])
    scale = np.ones_like(zs)
    bottom = zs < cap
    top = zs > length - cap
    scale[bottom] = np.sin(np.arccos(np.clip(1 - zs[bottom] / cap, -1, 1)))
    scale[top] = np.sin(np.arccos(np.clip(1 - (length - zs[top]) / cap, -1, 1)))
    if flare:
        scale *= 1 + flare * np.clip(1 - zs / (0.35 * length), 0, 1) ** 2
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    c, s = np.cos(th), np.sin(th)
    e = 2.0 / exponent
    ux = np.sign(c) * np.abs(c) ** e
    uy = np.sign(s) * np.abs(s) ** e
    V = [np.array([0.0, 0.0, 0.0])]
    for z, k in zip(zs, scale):
        V.extend(np.stack([rx * k * ux, ry * k * uy, np.full(n_around, z)], 1))
    V.append(np.array([0.0, 0.0, length]))
    V = np.array(V)
    F = []
    nr = len(zs)
    ring = lambda r, j: 1 + r * n_around + (j % n_around)
    for j in range(n_around):
        F.append([0, ring(0, j + 1), ring(0, j)])
    for r in range(nr - 1):
        for j in range(n_around):
            a, b, c2, d = ring(r, j), ring(r, j + 1), ring(r + 1, j + 1), ring(r + 1, j)
            F.append([a, b, c2])
            F.append([a, c2, d])
    top_i = len(V) - 1
    for j in range(n_around):
        F.append([top_i, ring(nr - 1, j), ring(nr - 1, j + 1)])
    return V, np.array(F, dtype=np.int64)


def body_mesh(model: BodyModel, pose: Pose, body: str = "superquadric"):
    """World mesh of the body in ``pose``.

    Returns (vertices (V, 3) world metres, faces (F, 3), face_segment (F,),
    texture coordinates (V, 3): segment-local metres, so the texture moves with the body).
    """
    if body == "superquadric":
        m = model.mesh(pose)
        return m.vertices, m.faces, m.face_segment, m.vertex_local
    T = model.forward_kinematics(pose)
    Vs, Fs, Ls, Ts = [], [], [], []
    off = 0
    for i, seg in enumerate(model.segments):
        q = seg.shape
        flare = 0.25 if seg.name == "trunk" else 0.0
        V, F = _rounded_box_mesh(q.z0, q.x0 * 0.92, q.y0 * 0.92, flare=flare)
        if seg.name == "trunk":  # a loose shirt hangs a little below the waist
            V[:, 2] -= 0.04
        Vw = V @ T[i, :3, :3].T + T[i, :3, 3]
        Vs.append(Vw)
        Ts.append(V)
        Fs.append(F + off)
        Ls.append(np.full(len(F), i))
        off += len(V)
    return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(Ls), np.concatenate(Ts)


# ------------------------------------------------------------------------ rendering
_ALBEDO = np.array([
    [0.55, 0.25, 0.22],  # trunk: a red shirt
    [0.80, 0.62, 0.50], [0.80, 0.62, 0.50],  # neck, head: skin
    [0.50, 0.24, 0.20], [0.78, 0.60, 0.48], [0.78, 0.60, 0.48],  # right arm: sleeve, skin
    [0.50, 0.24, 0.20], [0.78, 0.60, 0.48], [0.78, 0.60, 0.48],  # left arm
    [0.20, 0.24, 0.45], [0.20, 0.24, 0.45], [0.15, 0.15, 0.15],  # right leg: jeans, shoe
    [0.20, 0.24, 0.45], [0.20, 0.24, 0.45], [0.15, 0.15, 0.15],  # left leg
])


def render_frame(rig: Rig, model: BodyModel, pose: Pose, backgrounds, *, body: str = "superquadric",
                 rng: np.random.Generator, noise_sigma: float = 2.0, gain: float = 1.0,
                 shadows: bool = True, colour: bool = True):
    """Render one frame in every camera.

    ``backgrounds`` is a list of (plate RGB uint8, floor mask) per camera.
    Returns (images RGB uint8 per camera, labels (H, W) int16 per camera, -1 background).
    """
    V, F, L, Tc = body_mesh(model, pose, body)
    images, labels = [], []
    for cam, (plate, floor) in zip(rig, backgrounds):
        r = rasterize(cam, V, F, L)
        bg = soft_shadow(plate, r.mask, 0.35, floor=floor) if shadows else plate
        if gain != 1.0:
            bg = np.clip(bg.astype(np.float32) * gain, 0, 255).astype(np.uint8)
        alb = _ALBEDO * gain if colour else np.repeat(_ALBEDO.mean(1, keepdims=True), 3, 1) * gain
        img = shade(r, F, V, albedo_per_label=np.clip(alb, 0, 1), texture_coords_v3=Tc, background=bg,
                    noise_sigma=noise_sigma, rng=rng)
        if not colour:
            img = np.repeat(img.mean(axis=2, keepdims=True).astype(np.uint8), 3, axis=2)
        images.append(img)
        labels.append(r.label)
    return images, labels


def _imwrite(path: Path, img: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise MocapError(f"cannot write image {path}")


def make_take_iter(out_dir, spec: TakeSpec = TakeSpec(), model: BodyModel | None = None) -> Iterator[int]:
    """Write the take frame by frame, yielding the number of frames written so far."""
    from ..io.calibration import write_toml

    import shutil

    final = Path(out_dir)
    # written into a side folder and renamed at the end: an interrupted run never
    # leaves a half-written take where `make demo` would take it for a finished one
    out = final.with_name(final.name + ".partial")
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    rng = np.random.default_rng(spec.seed)
    rig = ring_rig(spec.n_cameras, spec.size, distortion=spec.distortion, seed=spec.seed)
    model = model or synthetic_body(spec.stature_m, spec.build)
    poses = motion(model, spec.frames, spec.fps, spec.motion, spec.seed)
    write_toml(rig, out / "calibration.toml")
    backgrounds = []
    for i, cam in enumerate(rig):
        plate, floor = textured_background(cam.size, np.random.default_rng(1000 + 7 * spec.seed + i),
                                           colour=spec.colour, return_floor=True)
        backgrounds.append((plate, floor))
        if spec.plates:  # the plate is captured at another time: its own sensor noise
            noisy = np.clip(plate + rng.normal(0, spec.noise_sigma, plate.shape), 0, 255).astype(np.uint8)
            _imwrite(out / "background" / f"{cam.name}.png", noisy)
    gt = out / "ground_truth"
    gt.mkdir(exist_ok=True)
    model.save_json(gt / "model.json")
    joints = np.stack([model.joints(p) for p in poses])
    write_joints_csv(gt / "joints.csv", np.arange(spec.frames), joints)
    (gt / "poses.json").write_text(json.dumps({"fps": spec.fps, "poses": [p.to_dict() for p in poses]}))
    (out / "take.toml").write_text(
        "# synthetic take written by mocap.core.model.synthetic\n"
        f"fps = {spec.fps}\nsynthetic = true\n\n[spec]\n"
        + "".join(f"{k} = {json.dumps(list(v) if isinstance(v, tuple) else v)}\n" for k, v in asdict(spec).items()))
    yield 0
    for f, pose in enumerate(poses):
        gain = 1.0 + spec.brightness_jitter * float(np.sin(1.7 * f + 0.3 * spec.seed))
        images, labels = render_frame(rig, model, pose, backgrounds, body=spec.body, rng=rng,
                                      noise_sigma=spec.noise_sigma, gain=gain, shadows=spec.shadows,
                                      colour=spec.colour)
        for cam, img, lab in zip(rig, images, labels):
            _imwrite(out / "images" / cam.name / f"{f:06d}.png", img if spec.colour else img[..., 0])
            _imwrite(gt / "labels" / cam.name / f"{f:06d}.png", (lab + 1).astype(np.uint8))
        if f + 1 < len(poses):
            yield f + 1
    if final.exists():
        shutil.rmtree(final)
    out.rename(final)
    yield len(poses)


def make_take(out_dir, spec: TakeSpec = TakeSpec(), model: BodyModel | None = None, progress: bool = False) -> Path:
    """Write a synthetic take folder (see the module docstring); returns its path."""
    it = make_take_iter(out_dir, spec, model)
    if progress:
        from tqdm import tqdm

        with tqdm(total=spec.frames, desc="rendering synthetic take", unit="frame") as bar:
            for n in it:
                bar.n = n
                bar.refresh()
    else:
        for _ in it:
            pass
    return Path(out_dir)
