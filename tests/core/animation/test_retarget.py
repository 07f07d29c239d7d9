"""core.animation.retarget: world-space rotation transfer through both rigs' rest frames."""
import numpy as np
import pytest

from mocap.core.animation.blender_convert import BONE_FROM_SEGMENT, bone_rest, vec_roll_to_matrix
from mocap.core.model.body_model import Pose
from mocap.core.model.anthropometry import default_model
from mocap.core.animation.retarget import (BUILTIN_MAPS, RetargetError, basis_matrices, leg_length, load_map,
                                           retarget_matrices)


def source_rig(n=12, seed=0):
    """The default model's bone rest matrices and posed bone matrices over ``n`` random poses."""
    m = default_model()
    rest_root = m.standing_pose().root_translation
    br = bone_rest(m, rest_root)
    rng = np.random.default_rng(seed)
    rot = rng.normal(0, 0.5, (n, 15, 3))
    tr = rest_root + rng.normal(0, 0.1, (n, 3))
    T = m.forward_kinematics_batch(tr, rot)
    P = T.copy()
    P[..., :3, :3] = T[..., :3, :3] @ BONE_FROM_SEGMENT
    return br, P


def target_rig(bmap, br, *, scale=0.9, a_pose_deg=45.0, seed=1, extra_spine=2):
    """A target armature in an A-pose with other rolls and proportions, extra unmapped
    spine bones and a top 'root' bone: (names, parents, rest (B, 4, 4))."""
    rng = np.random.default_rng(seed)
    src = list(br.names)
    names, parents, heads, dirs = ["root"], [-1], [np.zeros(3)], [np.array([0, 1.0, 0])]

    def add(name, parent, head, d):
        names.append(name)
        parents.append(names.index(parent))
        heads.append(np.asarray(head, float))
        dirs.append(np.asarray(d, float))

    def H(b):
        return br.heads[src.index(b)] * scale

    def D(b):
        return br.tails[src.index(b)] - br.heads[src.index(b)]

    t = bmap.bones
    add(t["spine"], "root", H("spine"), [0, 0, 1])
    last = t["spine"]
    for k in range(extra_spine):
        add(f"chest{k}", last, H("spine") + (k + 1) * (H("neck") - H("spine")) / (extra_spine + 1), [0, 0.05, 1])
        last = f"chest{k}"
    add(t["neck"], last, H("neck"), D("neck"))
    add(t["head"], t["neck"], H("head"), D("head"))
    for s, sgn in (("L", 1), ("R", -1)):
        c, si = np.cos(np.radians(a_pose_deg)), np.sin(np.radians(a_pose_deg))
        arm = np.array([sgn * c, 0.0, -si])
        sh = H(f"upper_arm.{s}")
        add(t[f"upper_arm.{s}"], last, sh, arm)
        el = sh + arm * np.linalg.norm(D(f"upper_arm.{s}")) * scale
        add(t[f"forearm.{s}"], t[f"upper_arm.{s}"], el, arm)
        wr = el + arm * np.linalg.norm(D(f"forearm.{s}")) * scale
        add(t[f"hand.{s}"], t[f"forearm.{s}"], wr, arm)
        for b, p in ((f"thigh.{s}", t["spine"]), (f"shin.{s}", t[f"thigh.{s}"]), (f"foot.{s}", t[f"shin.{s}"])):
            add(t[b], p, H(b), D(b) + rng.normal(0, 0.02, 3))
    rolls = rng.uniform(-np.pi, np.pi, len(names))
    rest = np.zeros((len(names), 4, 4))
    rest[:, 3, 3] = 1
    rest[:, :3, :3] = vec_roll_to_matrix(np.array(dirs), rolls)
    rest[:, :3, 3] = np.array(heads)
    return names, parents, rest


def fk_from_basis(rest, parents, basis):
    pose = np.empty_like(basis)
    for t, p in enumerate(parents):
        ref = rest[t] if p < 0 else pose[:, p] @ np.linalg.inv(rest[p]) @ rest[t]
        pose[:, t] = ref @ basis[:, t]
    return pose


@pytest.mark.parametrize("map_name", BUILTIN_MAPS)
def test_directions_match_within_a_degree(map_name):
    bmap = load_map(map_name)
    br, P = source_rig()
    names, parents, rest = target_rig(bmap, br)
    pairs = [(names.index(t), list(br.names).index(s)) for s, t in bmap.bones.items()]
    root = (names.index(bmap.bones["spine"]), list(br.names).index("spine"))
    scale = leg_length(rest, names, [bmap.bones[b] for b in ("thigh.L", "shin.L", "foot.L")]) / \
        leg_length(br.matrices, br.names, ("thigh.L", "shin.L", "foot.L"))
    assert scale == pytest.approx(0.9, abs=0.01)
    pose = retarget_matrices(br.matrices, P, rest, parents, pairs, root, scale=scale)
    basis = basis_matrices(rest, parents, pose)
    again = fk_from_basis(rest, parents, basis)          # what Blender evaluates from the keys
    np.testing.assert_allclose(again, pose, atol=1e-5)
    for t, s in pairs:
        a = again[:, t, :3, 1]
        b = P[:, s, :3, 1]
        ang = np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))
        assert ang.max() < 1.0, (names[t], ang.max())
    # the root moves by the scaled source displacement
    d_src = P[:, root[1], :3, 3] - br.matrices[root[1], :3, 3]
    np.testing.assert_allclose(again[:, root[0], :3, 3] - rest[root[0], :3, 3], scale * d_src, atol=1e-5)
    # unmapped spine bones follow their parent rigidly
    c0 = names.index("chest0")
    rel_rest = np.linalg.inv(rest[parents[c0]]) @ rest[c0]
    rel = np.linalg.inv(again[:, parents[c0]]) @ again[:, c0]
    np.testing.assert_allclose(rel, np.broadcast_to(rel_rest, rel.shape), atol=1e-5)


def test_scaled_rotation_parts_and_rest_pose_identity():
    bmap = load_map("mixamo")
    br, _ = source_rig(1)
    names, parents, rest = target_rig(bmap, br, a_pose_deg=0.0)
    pairs = [(names.index(t), list(br.names).index(s)) for s, t in bmap.bones.items()]
    root = (names.index(bmap.bones["spine"]), 0)
    src_rest = br.matrices.copy()
    src_rest[:, :3, :3] *= 100.0                     # an armature object scaled 0.01
    pose = retarget_matrices(src_rest, src_rest[None], rest, parents, pairs, root)
    for t, s in pairs:
        assert np.degrees(np.arccos(np.clip(pose[0, t, :3, 1] @ br.matrices[s, :3, 1], -1, 1))) < 1e-4


def test_user_map_and_errors(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('[bones]\nspine = "Hips"\n"thigh.L" = "UpLeg.L"\n')
    assert load_map(p).bones == {"spine": "Hips", "thigh.L": "UpLeg.L"}
    p.write_text('[bones]\n"thigh.L" = "UpLeg.L"\n')
    with pytest.raises(RetargetError, match="root"):
        load_map(p)
    with pytest.raises(RetargetError, match="neither a shipped map"):
        load_map("no_such_map")


def test_bent_knee_rest_keeps_the_feet_at_rest_height():
    """A target whose rest knees are bent (a metarig's) straightens them when the source
    stands straight; with ``feet`` the root rises by what keeps the feet's mean height at
    the target's rest height (without it they sink by the lost length)."""
    bmap = load_map("mixamo")
    br, _ = source_rig(1)
    names, parents, rest = target_rig(bmap, br, scale=1.0)
    t = {k: names.index(v) for k, v in bmap.bones.items()}
    for side in "LR":                         # knees 5 cm forward in the target's rest
        th, sh, ft = t[f"thigh.{side}"], t[f"shin.{side}"], t[f"foot.{side}"]
        rest[sh, 1, 3] -= 0.05
        for b, c in ((th, sh), (sh, ft)):     # bones point head -> child's head, as in Blender
            rest[b, :3, :3] = vec_roll_to_matrix((rest[c, :3, 3] - rest[b, :3, 3])[None], np.array([0.3]))[0]
    pairs = [(names.index(v), list(br.names).index(k)) for k, v in bmap.bones.items()]
    root = (t["spine"], list(br.names).index("spine"))
    feet = [t["foot.L"], t["foot.R"]]
    up = np.array([0.0, 0.0, 1.0])
    plain = retarget_matrices(br.matrices, br.matrices[None], rest, parents, pairs, root)
    held = retarget_matrices(br.matrices, br.matrices[None], rest, parents, pairs, root, feet=feet, up=up)
    sink = plain[0, feet, 2, 3] - rest[feet, 2, 3]
    assert np.all(sink < -2e-3)               # the straightened legs are longer: the feet sink
    np.testing.assert_allclose(held[0, feet, 2, 3].mean(), rest[feet, 2, 3].mean(), atol=1e-9)
    # only the height of the root pair (and all below it) changes, by a constant
    np.testing.assert_allclose(held[0, :, :3, :3], plain[0, :, :3, :3], atol=1e-12)
    d = held[0, 1:, :3, 3] - plain[0, 1:, :3, 3]          # bone 0: the unmapped top bone, not moved
    assert d[0, 2] > 2e-3                                  # raised by what the feet sank
    np.testing.assert_allclose(d, np.broadcast_to([0, 0, d[0, 2]], d.shape), atol=1e-12)


def test_save_map_round_trip_with_properties_and_guess(tmp_path):
    from mocap.core.animation.retarget import BoneMap, check_map, guess_map, save_map

    m = BoneMap({"spine": "Hips \"main\"", "thigh.L": "UpLeg.L", "hand.R": "ñ:hand"}, "mine",
                {"UpLeg.L": {"IK_FK": 1.0, "flag": True, "mode": "fk", "n": 3}})
    p = save_map(m, tmp_path / "sub" / "mine.toml", comment="two\nlines")
    back = load_map(p)
    assert back.bones == m.bones and back.properties == m.properties
    assert load_map("rigify").properties["upper_arm_parent.L"] == {"IK_FK": 1.0}
    with pytest.raises(RetargetError, match="name it .toml"):
        save_map(m, tmp_path / "mine.txt")
    names = list(load_map("unreal").bones.values()) + ["root", "spine_01"]
    assert guess_map(names).name == "unreal"
    with pytest.raises(RetargetError, match=r"the closest, 'unreal', lacks 'hand_l'"):
        guess_map([n for n in names if n != "hand_l"])
    with pytest.raises(RetargetError, match=r"lacks 2 bone\(s\) that the map 'unreal' names \(missing: "
                                            r"'hand_l', 'foot_r'\)"):
        check_map(load_map("unreal"), [n for n in names if n not in ("hand_l", "foot_r")])
    kept = check_map(load_map("unreal"), [n for n in names if n != "hand_l"], allow_missing=True)
    assert len(kept) == 14 and ("hand.L", "hand_l") not in kept
    with pytest.raises(RetargetError, match="root bone 'pelvis'"):
        check_map(load_map("unreal"), [n for n in names if n != "pelvis"], allow_missing=True)
    p.write_text('[bones]\nspine = "a"\n\n[properties]\n"a" = 3\n')
    with pytest.raises(RetargetError, match=r"\[properties\] must hold"):
        load_map(p)
