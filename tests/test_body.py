"""Body model loading and forward kinematics: the fast path equals smplx's full forward."""
import pickle

import numpy as np
import pytest
from smplx.joint_names import SMPLH_JOINT_NAMES
from smplx.vertex_ids import vertex_ids

from contactprep import body
from contactprep import skeletons as K
from contactprep import synth
from contactprep.io import InputError
from contactprep.skeletons import SMPLH_HEEL_VERTICES, SMPLH_PARENTS

GENDERS = ("male", "female", "neutral")


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("body_models")
    for g in GENDERS:
        synth.make_body_model(root / "smplh" / g / "model.npz", g, seed=1)
    return root


@pytest.fixture
def one_thread():
    torch = pytest.importorskip("torch")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def random_motion(rng, n, width=156, scale=0.6):
    poses = rng.normal(scale=scale, size=(n, width))
    poses[: n // 4, :66] *= 3.0            # some large angles, up to and beyond pi
    poses[0] = 0.0                         # the rest pose (zero rotations) too
    trans = rng.normal(scale=3.0, size=(n, 3))
    betas = rng.normal(scale=1.0, size=16)
    return poses, trans, betas


@pytest.mark.parametrize("gender", GENDERS)
def test_fast_path_equals_smplx(models, gender, one_thread):
    path = body.find_model_file(models, gender)
    model = body.load_model(path)
    layer = body.smplx_layer(path, gender, num_betas=16)
    rng = np.random.default_rng(GENDERS.index(gender))
    poses, trans, betas = random_motion(rng, 96)
    joints, heels = body.joints_and_heels(model, poses, trans, betas, chunk=40)
    ref_joints, ref_heels = body.joints_smplx(layer, poses, trans, betas, batch=50)
    assert joints.shape == (96, 22, 3) and joints.dtype == np.float32
    assert heels.shape == (96, 2, 3) and heels.dtype == np.float32
    assert np.abs(joints - ref_joints).max() < 1e-5
    assert np.abs(heels - ref_heels).max() < 1e-5
    # The joints-only call gives the same joints; smplx with betas 16 uses all of them.
    assert np.array_equal(body.joints_from_poses(model, poses, trans, betas, chunk=40), joints)
    moved = body.joints_from_poses(model, poses, trans, betas + np.eye(16)[15], chunk=40)
    assert np.abs(moved - joints).max() > 1e-4


def test_general_model_heels_use_hand_joints(models, tmp_path, one_thread):
    """Heel vertices skinned to hand joints and with dense pose blend shapes: still exact."""
    arrays = body.read_model_arrays(body.find_model_file(models, "male"))
    rng = np.random.default_rng(7)
    arrays = {k: np.array(v, dtype=np.float64) if v.dtype.kind == "f" else v for k, v in arrays.items()}
    for v in SMPLH_HEEL_VERTICES:
        w = np.zeros(52)
        w[[7, 10, 4, 25, 40]] = rng.dirichlet(np.ones(5))   # ankle, toe, knee, two finger joints
        arrays["weights"][v] = w
        arrays["posedirs"][v] = rng.normal(scale=0.01, size=(3, 459))
    path = tmp_path / "general.npz"
    np.savez(path, **arrays)
    model = body.load_model(path)
    layer = body.smplx_layer(path, "male")
    poses, trans, betas = random_motion(rng, 64)
    joints, heels = body.joints_and_heels(model, poses, trans, betas, chunk=17)
    ref_joints, ref_heels = body.joints_smplx(layer, poses, trans, betas)
    assert np.abs(joints - ref_joints).max() < 1e-5
    assert np.abs(heels - ref_heels).max() < 1e-5
    # Hands now move the heels: the SMPL-X layout must read them from 75:165.
    smplx_poses = np.concatenate([poses[:, :66], rng.normal(size=(64, 9)), poses[:, 66:]], axis=1)
    j2, h2 = body.joints_and_heels(model, smplx_poses, trans, betas)
    assert np.abs(j2 - joints).max() < 1e-6 and np.abs(h2 - heels).max() < 1e-6
    _, h_flat = body.joints_and_heels(model, poses[:, :66], trans, betas)
    hands_zero = poses.copy()
    hands_zero[:, 66:] = 0.0
    _, h_zero = body.joints_and_heels(model, hands_zero, trans, betas)
    assert np.abs(h_flat - h_zero).max() < 1e-6
    assert np.abs(h_flat - heels).max() > 1e-4


def test_layouts_and_chunking(models):
    model = body.load_model(body.find_model_file(models, "female"))
    rng = np.random.default_rng(3)
    poses, trans, betas = random_motion(rng, 50)
    ref = body.joints_from_poses(model, poses, trans, betas)
    smplx_poses = np.concatenate([poses[:, :66], np.zeros((50, 9)), poses[:, 66:]], axis=1)
    assert np.abs(body.joints_from_poses(model, smplx_poses, trans, betas) - ref).max() < 1e-6
    assert np.abs(body.joints_from_poses(model, poses[:, :66], trans, betas) - ref).max() < 1e-6
    for chunk in (1, 7, 50, 1000):
        assert np.abs(body.joints_from_poses(model, poses, trans, betas, chunk=chunk) - ref).max() < 1e-6
    # Fewer betas than shape directions: the rest count as zero.
    short = body.joints_from_poses(model, poses, trans, betas[:10])
    padded = body.joints_from_poses(model, poses, trans, np.r_[betas[:10], np.zeros(6)])
    assert np.abs(short - padded).max() < 1e-6
    with pytest.raises(ValueError, match="columns"):
        body.joints_from_poses(model, poses[:, :72], trans, betas)
    with pytest.raises(ValueError, match="trans"):
        body.joints_from_poses(model, poses, trans[:-1], betas)
    bad = poses.copy()
    bad[10, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        body.joints_from_poses(model, bad, trans, betas)


@pytest.mark.parametrize("only", [(0, 7, 8, 10, 11), (20,), (15, 10)])
def test_only_some_joints_posed_are_bit_identical(models, only):
    """``only=``: those joints and their ancestors posed, bit for bit the full result (two
    chunks, so the chunking is covered too); every other row NaN. The contact detector's
    joints are the legs' chains: 9 rows."""
    model = body.load_model(body.find_model_file(models, "male"))
    poses, trans, betas = random_motion(np.random.default_rng(8), 70)
    full = body.joints_from_poses(model, poses, trans, betas, chunk=40)
    part = body.joints_from_poses(model, poses, trans, betas, chunk=40, only=only)
    posed = set(only)
    for j in only:
        while j > 0:
            j = int(SMPLH_PARENTS[j])
            posed.add(j)
    posed = sorted(posed | {0})
    assert np.array_equal(part[:, posed], full[:, posed])
    assert np.isnan(np.delete(part, posed, axis=1)).all()
    if only == (0, 7, 8, 10, 11):
        from contactprep.contacts import CONTACT_JOINTS
        assert CONTACT_JOINTS == only and posed == [0, 1, 2, 4, 5, 7, 8, 10, 11]
    with pytest.raises(ValueError, match="only must name body joints"):
        body.joints_from_poses(model, poses, trans, betas, only=(22,))


def test_rest_pose_feet_on_the_ground(models):
    """AMASS's root rotation (+90 deg about x) and trans = (0, 0, J0_y - J0_z - sole): soles at z=0."""
    model = body.load_model(body.find_model_file(models, "neutral"))
    rest = model.rest_joints()
    sole = model.v_template[list(SMPLH_HEEL_VERTICES), 1].mean()
    poses = np.zeros((2, 156))
    poses[:, 0] = np.pi / 2
    trans = np.tile([0.0, 0.0, rest[0, 1] - rest[0, 2] - sole], (2, 1))
    joints, heels = body.joints_and_heels(model, poses, trans, np.zeros(16))
    assert np.abs(heels[..., 2]).max() < 1e-5
    height = model.v_template[:, 1].max() - model.v_template[:, 1].min()
    assert 1.6 < height < 1.8
    assert 0.06 < joints[0, 7, 2] < 0.11 and 0.015 < joints[0, 10, 2] < 0.05   # ankle, toe joint
    assert np.all(joints[0, [10, 11], 1] < joints[0, [7, 8], 1])               # toes point -y
    # The heel vertices are behind (+y in this world) the ankles and below them.
    assert np.all(heels[0, :, 1] > joints[0, [7, 8], 1])
    assert np.all(heels[0, :, 2] < joints[0, [7, 8], 2] - 0.05)


def test_find_model_file_layouts(tmp_path, models):
    src = body.find_model_file(models, "male")
    assert src == models / "smplh" / "male" / "model.npz"
    assert body.find_model_file(models / "smplh", b"male") == src     # bytes gender, smplh folder
    assert body.find_model_file(src, "female") == src                 # a file is used as given
    sx = tmp_path / "smplx_layout"
    (sx / "smplh").mkdir(parents=True)
    (sx / "smplh" / "SMPLH_FEMALE.pkl").write_bytes(b"")
    assert body.find_model_file(sx, "female").name == "SMPLH_FEMALE.pkl"   # only thing there
    (sx / "smplh" / "SMPLH_FEMALE.npz").write_bytes(b"")
    assert body.find_model_file(sx, "Female").name == "SMPLH_FEMALE.npz"   # npz preferred
    with pytest.raises(InputError, match="no SMPL-H model for gender 'male'"):
        body.find_model_file(sx, "male")
    with pytest.raises(InputError, match="does not exist"):
        body.find_model_file(tmp_path / "nowhere", "male")
    with pytest.raises(ValueError, match="unknown gender"):
        body.find_model_file(models, "robot")


def test_load_model_pickle_and_errors(tmp_path, models):
    src = body.find_model_file(models, "neutral")
    ref = body.load_model(src)
    arrays = body.read_model_arrays(src)
    pkl = tmp_path / "SMPLH_NEUTRAL.pkl"
    with open(pkl, "wb") as fh:
        pickle.dump(dict(arrays), fh)
    m = body.load_model(pkl)
    assert np.array_equal(m.rest_joints(), ref.rest_joints())
    assert np.array_equal(m.parents, SMPLH_PARENTS) and m.parents[0] == -1
    missing = dict(arrays)
    del missing["weights"]
    np.savez(tmp_path / "missing.npz", **missing)
    with pytest.raises(InputError, match=r"missing\.npz: body model lacks keys \['weights'\]"):
        body.load_model(tmp_path / "missing.npz")
    wrong = dict(arrays)
    wrong["posedirs"] = wrong["posedirs"][:, :, :207]   # a plain SMPL posedirs
    np.savez(tmp_path / "wrong.npz", **wrong)
    (tmp_path / "broken.npz").write_bytes(b"PK\x03\x04 not really")
    for name, message in (("wrong.npz", "posedirs has shape"), ("broken.npz", "broken.npz")):
        with pytest.raises(InputError, match=message):
            body.load_model(tmp_path / name)


def test_smpl_to_mmm_is_a_rotation_then_the_scale():
    """AMASS world (metres, z up) -> MMM units (y up): a proper rotation (a mirror would swap
    left and right of the facing direction), -90 degrees about x, times 480 / 0.75; and its
    inverse."""
    from contactprep.skeletons import MMM_UNITS_PER_METRE, mmm_mm_to_smpl, smpl_to_mmm_mm

    m = smpl_to_mmm_mm(np.eye(3)) / MMM_UNITS_PER_METRE   # rows: images of x, y, z
    np.testing.assert_array_equal(m, [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    assert np.linalg.det(m) == 1.0 and MMM_UNITS_PER_METRE == 640.0
    v = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(mmm_mm_to_smpl(smpl_to_mmm_mm(v)), v, atol=1e-12)


def test_joint_basis_over_the_used_vertices_is_the_full_sum_bit_for_bit(models):
    """The joint basis sums only the vertices J_regressor uses; einsum adds the terms of
    the full sum in order, so the zeros it leaves out change no bit. Checked on the synth
    models and on random sparse regressors with values of every sign and scale."""
    def full(jreg, dirs):
        return np.einsum("jv,vks->jks", jreg, dirs)

    m = body.load_model(body.find_model_file(models, "female"), posedirs=False)
    assert m._joint_basis()[1].tobytes() == full(m.J_regressor, m.shapedirs).tobytes()
    rng = np.random.default_rng(3)
    for _ in range(10):
        jreg = np.zeros((52, 700))
        for j in range(52):
            cols = rng.choice(700, size=rng.integers(1, 40), replace=False)
            jreg[j, cols] = rng.normal(size=cols.size) * 10.0 ** rng.integers(-3, 3, cols.size)
        dirs = rng.normal(size=(700, 3, 16)) * 10.0 ** rng.integers(-4, 2, (700, 1, 1))
        model = body.BodyModel(np.zeros((700, 3)), dirs, None, jreg, None, np.arange(-1, 51),
                               None)
        assert model._joint_basis()[1].tobytes() == full(jreg, dirs).tobytes()


# ---------------------------------------------------------------- edges a wrong version passed (body)
def _arrays(models, gender="male"):
    return dict(body.read_model_arrays(body.find_model_file(models, gender)))


def test_tiny_rotations_match_smplx(models, one_thread):  # noqa: F811
    """Joint rotations of 1e-5..1e-3 rad (where sin(t)/t and (1 - cos t)/t^2 must not be
    floored): still smplx's joints to 1e-5 m."""
    path = body.find_model_file(models, "female")
    model, layer = body.load_model(path), body.smplx_layer(path, "female")
    rng = np.random.default_rng(5)
    poses, trans, betas = random_motion(rng, 24)
    poses *= 10.0 ** rng.uniform(-5, -3, size=(24, 1)) / np.abs(poses).max()
    joints = body.joints_from_poses(model, poses, trans, betas)
    ref, _ = body.joints_smplx(layer, poses, trans, betas)
    assert np.abs(joints - ref).max() < 1e-5


def test_more_betas_than_shape_directions_use_the_first_ones(models, tmp_path, one_thread):  # noqa: F811
    """A model with 10 shape directions and AMASS's 16 betas: as smplx, the first 10 count."""
    arrays = _arrays(models)
    arrays["shapedirs"] = arrays["shapedirs"][:, :, :10]
    np.savez(tmp_path / "ten.npz", **arrays)
    model, layer = body.load_model(tmp_path / "ten.npz"), body.smplx_layer(tmp_path / "ten.npz", "male")
    poses, trans, betas = random_motion(np.random.default_rng(6), 12)
    joints, heels = body.joints_and_heels(model, poses, trans, betas)
    ref_j, ref_h = body.joints_smplx(layer, poses, trans, betas)
    assert np.abs(joints - ref_j).max() < 1e-5 and np.abs(heels - ref_h).max() < 1e-5


def test_uint32_root_parent_is_read_as_minus_one(models, tmp_path):
    """Some releases store the root's parent as uint32 max: parents[0] is -1 all the same,
    and the joints are those of the model stored with -1."""
    arrays = _arrays(models)
    kt = np.asarray(arrays["kintree_table"]).astype(np.int64)
    kt[0, 0] = 2 ** 32 - 1
    arrays["kintree_table"] = kt.astype(np.uint32)
    np.savez(tmp_path / "u32.npz", **arrays)
    m = body.load_model(tmp_path / "u32.npz")
    assert m.parents[0] == -1 and np.array_equal(m.parents[1:], SMPLH_PARENTS[1:])
    ref = body.load_model(body.find_model_file(models, "male"))
    poses, trans, betas = random_motion(np.random.default_rng(7), 8)
    assert np.array_equal(body.joints_from_poses(m, poses, trans, betas),
                          body.joints_from_poses(ref, poses, trans, betas))


@pytest.mark.parametrize("joint, parent", [(5, 5), (9, -3)])
def test_kintree_with_a_self_or_negative_parent_is_refused(models, tmp_path, joint, parent):
    arrays = _arrays(models)
    kt = np.asarray(arrays["kintree_table"]).astype(np.int64)
    kt[0, joint] = parent
    arrays["kintree_table"] = kt
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputError, match="topological order"):
        body.load_model(tmp_path / "bad.npz")


def test_heels_from_a_model_loaded_without_posedirs_match_smplx(models, one_thread):  # noqa: F811
    """load_model(posedirs=False) defers the pose blend shapes; the heels need them, so the
    first joints_and_heels loads them: smplx's heel vertices all the same."""
    path = body.find_model_file(models, "neutral")
    lean = body.load_model(path, posedirs=False)
    assert lean.posedirs is None
    poses, trans, betas = random_motion(np.random.default_rng(9), 16)
    joints, heels = body.joints_and_heels(lean, poses, trans, betas)
    ref_j, ref_h = body.joints_smplx(body.smplx_layer(path, "neutral"), poses, trans, betas)
    assert np.abs(joints - ref_j).max() < 1e-5 and np.abs(heels - ref_h).max() < 1e-5


# ---------------------------------------------------------------- edges a wrong version passed (skeletons)
# TEMOS, temos/info/joints.py (MIT).
TEMOS_MMM_JOINTS = ["root", "BP", "BT", "BLN", "BUN", "LS", "LE", "LW", "RS", "RE", "RW", "LH",
                    "LK", "LA", "LMrot", "LF", "RH", "RK", "RA", "RMrot", "RF"]
TEMOS_MMM2SMPLH = {"root": "pelvis", "BP": "spine1", "BT": "spine3", "BLN": "neck", "BUN": "head",
                   "LS": "left_shoulder", "LE": "left_elbow", "LW": "left_wrist",
                   "RS": "right_shoulder", "RE": "right_elbow", "RW": "right_wrist",
                   "LH": "left_hip", "LK": "left_knee", "LA": "left_ankle", "LMrot": "left_heel",
                   "LF": "left_foot",
                   "RH": "right_hip", "RK": "right_knee", "RA": "right_ankle", "RMrot": "right_heel",
                   "RF": "right_foot"}
TEMOS_MMM_TREE = [[0, 1, 2, 3, 4], [3, 5, 6, 7], [3, 8, 9, 10], [0, 11, 12, 13, 14, 15],
                  [0, 16, 17, 18, 19, 20]]
TEMOS_MMM_FEET = ["LMrot", "RMrot", "LF", "RF"]
TEMOS_SMPL_FEET = ["left_ankle", "right_ankle", "left_foot", "right_foot"]

# The SMPL body tree by name (child: parent), and the fingers: <side>_<finger>1 hangs from
# the wrist of its side, <finger>2 from <finger>1, <finger>3 from <finger>2.
BODY_PARENT = {
    "left_hip": "pelvis", "right_hip": "pelvis", "spine1": "pelvis",
    "left_knee": "left_hip", "right_knee": "right_hip", "spine2": "spine1",
    "left_ankle": "left_knee", "right_ankle": "right_knee", "spine3": "spine2",
    "left_foot": "left_ankle", "right_foot": "right_ankle",
    "neck": "spine3", "left_collar": "spine3", "right_collar": "spine3", "head": "neck",
    "left_shoulder": "left_collar", "right_shoulder": "right_collar",
    "left_elbow": "left_shoulder", "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow", "right_wrist": "right_elbow",
}


def _parent_name(name):
    if name in BODY_PARENT:
        return BODY_PARENT[name]
    side, finger = name.split("_")
    k = int(finger[-1])
    return f"{side}_wrist" if k == 1 else f"{side}_{finger[:-1]}{k - 1}"


def test_smpl_body_joints_are_smplx_s_first_22():
    assert K.SMPL_JOINTS == tuple(SMPLH_JOINT_NAMES[:K.N_SMPL_BODY]) and K.N_SMPL_BODY == 22


def test_smplh_parents_follow_the_joint_names():
    """Every one of the 52 parents is the anatomical parent named above (a leg joint under
    the other leg, a hand under the other wrist: a wrong entry)."""
    names = SMPLH_JOINT_NAMES[:K.N_SMPLH_JOINTS]
    want = [-1] + [names.index(_parent_name(n)) for n in names[1:]]
    assert K.SMPLH_PARENTS.tolist() == want


def test_heel_vertices_are_smplx_s_left_and_right_heel():
    assert K.SMPLH_HEEL_VERTICES == (vertex_ids["smplh"]["LHeel"], vertex_ids["smplh"]["RHeel"])


def test_mmm_joints_come_from_temos_s_smplh_joints():
    """The joint order and the SMPL-H -> MMM correspondence are TEMOS's: the torso joint BT
    is spine3, the heels (LMrot, RMrot) are heel vertices, not ankles, LF is the left foot."""
    assert list(K.MMM_JOINTS) == TEMOS_MMM_JOINTS and K.N_MMM == 21
    assert K.MMM_FROM_SMPL == TEMOS_MMM2SMPLH


def test_mmm_bones_are_temos_s_kinematic_tree_and_the_foot_triangles():
    """The bones drawn: each chain of TEMOS's kinematic tree joint to joint, plus ankle-toe
    on each foot (the triangle ankle-heel-toe); each bone once."""
    chains = {(c[i], c[i + 1]) for c in TEMOS_MMM_TREE for i in range(len(c) - 1)}
    idx = TEMOS_MMM_JOINTS.index
    triangles = {(idx("LA"), idx("LF")), (idx("RA"), idx("RF"))}
    assert len(K.MMM_BONES) == len(set(K.MMM_BONES)) == 22
    assert set(K.MMM_BONES) == chains | triangles


def test_the_four_contact_channels_are_temos_s_feet_on_both_skeletons():
    """FOOT_JOINTS and its MMM indices are TEMOS's MMM feet; the SMPL joints HuMoR labels
    are TEMOS's SMPL feet (ankles and toe bases), in the same left/right, heel/toe order,
    and the plot labels say the same."""
    assert list(K.FOOT_JOINTS) == TEMOS_MMM_FEET
    assert [TEMOS_MMM_JOINTS[i] for i in K.FOOT_MMM_INDICES] == TEMOS_MMM_FEET
    assert [SMPLH_JOINT_NAMES[i] for i in K.FOOT_SMPL_INDICES] == TEMOS_SMPL_FEET
    assert K.FOOT_LABELS == ("left heel", "right heel", "left toe", "right toe")
    assert K.SMPL_FOOT_LABELS == ("left ankle", "right ankle", "left toe", "right toe")
