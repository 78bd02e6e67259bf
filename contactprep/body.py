"""SMPL-H body models: finding and loading them, and forward kinematics to the 22 body joints.

Two layouts of the same model are supported:

- AMASS's "extended SMPL+H" ``smplh/{male,female,neutral}/model.npz`` (16 shape directions),
- smplx's own ``SMPLH_{MALE,FEMALE,NEUTRAL}.npz`` or ``.pkl``.

Forward kinematics comes in two flavours that agree to ~1e-6 m (a test holds them to 1e-5):

- :func:`joints_from_poses`, the fast path the labeller uses: the shaped template's joints are
  regressed once per sequence (``J_regressor @ (v_template + shapedirs @ betas)``, with the
  regressor folded into the template and shape directions once per model), then the kinematic
  chain runs over the 22 body joints only, vectorised over time in float32, a chunk of frames at
  a time so memory stays bounded for any length. No vertex is skinned; :func:`joints_and_heels`
  adds the two heel vertices 3387/6787 (pose blend shapes and skinning for those two only).
- :func:`smplx_layer` + :func:`joints_smplx`, the straightforward reference: smplx's full
  forward pass with all 6890 vertices, loaded the way HuMoR loads AMASS models.

Poses use the AMASS SMPL+H layout ``(T, 156)``: 0:3 root orientation, 3:66 the 21 body joints,
66:111 left hand, 111:156 right hand. SMPL-X G ``(T, 165)`` poses are accepted too (0:66 body,
66:75 jaw and eyes, ignored; 75:165 hands) and ``(T, 66)`` body-only poses (hands flat): in every
case a SMPL-H model is used, so SMPL-X sequences get SMPL-H joints for the same body pose (the
skeletons differ slightly in shape space; contact labels only need consistent feet).

World coordinates are AMASS's: metres, z up.
"""
from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contactprep.io import InputError
from contactprep.skeletons import N_SMPL_BODY, N_SMPLH_JOINTS, SMPLH_HEEL_VERTICES

GENDERS = ("male", "female", "neutral")
MODEL_KEYS = ("v_template", "f", "J_regressor", "kintree_table", "weights", "posedirs", "shapedirs")


@dataclass(eq=False)
class BodyModel:
    """A SMPL-H model as plain numpy arrays (V=6890 vertices, J=52 joints).

    float64, except ``posedirs`` which keeps the file's float type (it is 76 MB in float64).
    """

    v_template: np.ndarray   # (V, 3) rest vertices, SMPL's y-up rest frame
    shapedirs: np.ndarray    # (V, 3, S) shape directions (S=16 for AMASS models)
    posedirs: np.ndarray     # (V, 3, 9*(J-1)) pose blend shapes on (R_j - I), j = 1..J-1
    J_regressor: np.ndarray  # (J, V)
    weights: np.ndarray      # (V, J) skinning weights
    parents: np.ndarray      # (J,) int64, parents[0] == -1, parents[j] < j
    faces: np.ndarray        # (F, 3) int64
    # posedirs, weights and faces are None after load_model(posedirs=False) until a use
    # needs them (complete_model)
    path: str = ""
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[-1])

    def rest_joints(self, betas=None) -> np.ndarray:
        """Regressed rest joints of the shaped template, ``(J, 3)`` float64 (y-up rest frame)."""
        jt, jdirs = self._joint_basis()
        if betas is None:
            return jt.copy()
        b = _betas(betas, self.num_betas)
        return jt + jdirs[:, :, : len(b)] @ b

    def shaped_vertices(self, index, betas=None) -> np.ndarray:
        """Shaped rest positions of some vertices, ``(len(index), 3)`` float64."""
        index = np.asarray(index)
        v = self.v_template[index].copy()
        if betas is not None:
            b = _betas(betas, self.num_betas)
            v += self.shapedirs[index][:, :, : len(b)] @ b
        return v

    def _joint_basis(self):
        # J_regressor is linear, so regress the template and each shape direction once per
        # model; a sequence's joints are then jt + jdirs @ betas (52x3x16 work, not 6890x...).
        if "joint_basis" not in self._cache:
            jt = self.J_regressor @ self.v_template
            # Only the vertices the regressor uses (312 of 6890 in SMPL-H): einsum sums over
            # v one term after another, so leaving out the zero terms leaves every bit as it
            # was (tests/test_body.py checks this), in 1/20 of the time.
            used = np.flatnonzero(self.J_regressor.any(axis=0))
            jdirs = np.einsum("jv,vks->jks", self.J_regressor[:, used], self.shapedirs[used])
            self._cache["joint_basis"] = (jt, jdirs)
        return self._cache["joint_basis"]


def _betas(betas, n_model) -> np.ndarray:
    b = np.asarray(betas, dtype=np.float64).reshape(-1)
    # Like smplx, use as many betas as the model has shape directions (AMASS stores 16).
    return b[:n_model]


def normalise_gender(gender) -> str:
    """'male'|'female'|'neutral' from str or bytes (AMASS stores either); ValueError otherwise."""
    if isinstance(gender, np.ndarray):
        gender = gender.item()
    if isinstance(gender, bytes):
        gender = gender.decode("utf-8", "replace")
    g = str(gender).strip().lower()
    if g not in GENDERS:
        raise ValueError(f"unknown gender {gender!r}; expected one of {GENDERS}")
    return g


def find_model_file(body_models_dir, gender) -> Path:
    """The SMPL-H model file for ``gender`` under ``body_models_dir``.

    Looked for, in order: ``smplh/{gender}/model.npz`` (AMASS layout), ``{gender}/model.npz``
    (the folder given is ``smplh`` itself), ``smplh/SMPLH_{GENDER}.npz``, ``SMPLH_{GENDER}.npz``
    (smplx layout), and only then the pickled ``SMPLH_{GENDER}.pkl`` in either place. A path
    to a file is returned as is (the user chose it). InputError when nothing is found.
    """
    g = normalise_gender(gender)
    root = Path(body_models_dir)
    if root.is_file():
        return root
    if not root.is_dir():
        raise InputError(root, "body model folder does not exist")
    up = g.upper()
    candidates = [
        root / "smplh" / g / "model.npz",
        root / g / "model.npz",
        root / "smplh" / f"SMPLH_{up}.npz",
        root / f"SMPLH_{up}.npz",
        root / "smplh" / f"SMPLH_{up}.pkl",
        root / f"SMPLH_{up}.pkl",
    ]
    for c in candidates:
        if c.is_file():
            return c
    looked = ", ".join(str(c.relative_to(root)) for c in candidates)
    raise InputError(root, f"no SMPL-H model for gender {g!r} (looked for {looked})")


def _as_array(x) -> np.ndarray:
    # smplx/MANO pickles hold scipy sparse matrices and chumpy arrays besides numpy ones.
    if hasattr(x, "toarray"):
        return np.asarray(x.toarray())
    if hasattr(x, "r") and not isinstance(x, np.ndarray):
        return np.asarray(x.r)
    return np.asarray(x)


@dataclass(frozen=True)
class _Deferred:
    """Shape and dtype of an npz member that was not read (``read_model_arrays(defer=...)``)."""

    shape: tuple
    dtype: np.dtype


def _npz_header(npz, key: str) -> _Deferred:
    # Only the .npy header of the member: its shape is checked, its data not read.
    with npz.zip.open(f"{key}.npy") as fh:
        version = np.lib.format.read_magic(fh)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read(fh)
    return _Deferred(tuple(shape), dtype)


def read_model_arrays(path, defer=()) -> dict:
    """The raw arrays of a model file (npz without pickle; .pkl only because the user chose it).

    ``defer``: npz keys returned as :class:`_Deferred` (shape and dtype only, data not read).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "body model file does not exist")
    if path.suffix == ".pkl":
        try:
            with open(path, "rb") as fh:
                data = pickle.load(fh, encoding="latin1")
        except ModuleNotFoundError as err:
            raise InputError(path, f"unpickling needs the {err.name!r} package "
                                   "(or convert the model to .npz)") from err
        except Exception as err:  # pickle raises many types on corrupt files
            raise InputError(path, f"cannot read pickled body model ({err})") from err
        if not isinstance(data, dict):
            raise InputError(path, "pickled body model is not a dict")
        missing = [k for k in MODEL_KEYS if k not in data]
        if missing:
            raise InputError(path, f"body model lacks keys {missing}")
        return {k: _as_array(v) for k, v in data.items() if k in MODEL_KEYS or k.startswith("hands_")}
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in MODEL_KEYS if k not in npz.files]
            if missing:
                raise InputError(path, f"body model lacks keys {missing}")
            return {k: (_npz_header(npz, k) if k in defer else npz[k])
                    for k in npz.files if k in MODEL_KEYS or k.startswith("hands_")}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise InputError(path, f"cannot read body model ({err})") from err


def load_model(path, *, posedirs: bool = True) -> BodyModel:
    """Load and validate a SMPL-H model file (either layout) -> :class:`BodyModel`.

    ``posedirs=False`` (the labeller without heel vertices: joints need only the rest shape
    and the regressor): the 76 MB pose blend shapes, the skinning weights and the faces of
    an npz are not read, only their shapes and types are checked from the members' headers;
    those fields are then None and the first use that needs them (``joints_and_heels``)
    loads and validates the whole model (:func:`complete_model`).
    """
    arrays = read_model_arrays(path, defer=() if posedirs else ("posedirs", "weights", "f"))
    try:
        v = np.asarray(arrays["v_template"], dtype=np.float64)
        shapedirs = np.asarray(arrays["shapedirs"], dtype=np.float64)
        posedirs, weights, faces = arrays["posedirs"], arrays["weights"], arrays["f"]
        for name, arr, kinds in (("posedirs", posedirs, "biuf"), ("weights", weights, "biuf"),
                                 ("f", faces, "biu")):  # the unread ones: their header's type
            if isinstance(arr, _Deferred) and arr.dtype.kind not in kinds:
                raise ValueError(f"{name} has dtype {arr.dtype}")
        if not isinstance(posedirs, _Deferred):
            posedirs = np.asarray(posedirs)  # 76 MB in float64: kept as stored
            if posedirs.dtype.kind != "f":
                posedirs = posedirs.astype(np.float64)
        jreg = np.asarray(arrays["J_regressor"], dtype=np.float64)
        if not isinstance(weights, _Deferred):
            weights = np.asarray(weights, dtype=np.float64)
        kintree = np.asarray(arrays["kintree_table"]).astype(np.int64)
        if not isinstance(faces, _Deferred):
            faces = np.asarray(faces).astype(np.int64)
    except (TypeError, ValueError) as err:
        raise InputError(path, f"body model arrays are not numeric ({err})") from err
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(path, f"v_template has shape {v.shape}, expected (V, 3)")
    nv = v.shape[0]
    nj = jreg.shape[0] if jreg.ndim == 2 else -1
    if nj != N_SMPLH_JOINTS or jreg.shape[1] != nv:
        raise InputError(path, f"J_regressor has shape {jreg.shape}, expected ({N_SMPLH_JOINTS}, {nv}) "
                               "(a SMPL-H model has 52 joints)")
    checks = {
        "weights": (weights, (nv, nj)),
        "posedirs": (posedirs, (nv, 3, 9 * (nj - 1))),
        "kintree_table": (kintree, (2, nj)),
    }
    for name, (arr, shape) in checks.items():
        if arr.shape != shape:
            raise InputError(path, f"{name} has shape {arr.shape}, expected {shape}")
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (nv, 3) or shapedirs.shape[2] < 1:
        raise InputError(path, f"shapedirs has shape {shapedirs.shape}, expected ({nv}, 3, S)")
    if len(faces.shape) != 2 or faces.shape[1] != 3 or (
            not isinstance(faces, _Deferred) and (faces.min(initial=0) < 0 or faces.max(initial=0) >= nv)):
        raise InputError(path, "faces 'f' are not (F, 3) vertex indices")
    for name, arr in (("v_template", v), ("shapedirs", shapedirs), ("posedirs", posedirs),
                      ("J_regressor", jreg), ("weights", weights)):
        if not isinstance(arr, _Deferred) and not np.isfinite(arr).all():
            raise InputError(path, f"{name} contains NaN or Inf")
    parents = kintree[0].copy()
    parents[0] = -1  # stored as -1 or as uint32 max, depending on the release
    if np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, nj)):
        raise InputError(path, "kintree_table parents are not in topological order")
    posedirs, weights, faces = (None if isinstance(a, _Deferred) else a  # complete_model
                                for a in (posedirs, weights, faces))
    return BodyModel(v, shapedirs, posedirs, jreg, weights, parents, faces, path=str(path))


def complete_model(model: BodyModel) -> BodyModel:
    """``model`` with the arrays ``load_model(posedirs=False)`` skipped loaded (the whole file
    validated again); a no-op for a complete model."""
    if model.posedirs is None:
        full = load_model(model.path)
        model.posedirs, model.weights, model.faces = full.posedirs, full.weights, full.faces
    return model


# --------------------------------------------------------------------------------------------
# Fast forward kinematics
# --------------------------------------------------------------------------------------------

def _pose_columns(n_dims: int) -> np.ndarray:
    """Column of each of the 52 joints' axis-angle in a pose row; -1 where it is absent (flat)."""
    cols = np.full(N_SMPLH_JOINTS, -1, dtype=np.int64)
    cols[:N_SMPL_BODY] = 3 * np.arange(N_SMPL_BODY)
    if n_dims == 156:
        cols[N_SMPL_BODY:] = 3 * np.arange(N_SMPL_BODY, N_SMPLH_JOINTS)
    elif n_dims == 165:  # SMPL-X: jaw, left eye, right eye sit at 66:75 before the hands
        cols[N_SMPL_BODY:] = 75 + 3 * np.arange(N_SMPLH_JOINTS - N_SMPL_BODY)
    elif n_dims != 66:
        raise ValueError(f"poses have {n_dims} columns; expected 156 (SMPL+H), 165 (SMPL-X) or 66 (body)")
    return cols


def _fk_plan(model: BodyModel, heels: bool, only: tuple | None = None) -> dict:
    """Which joints the chain must visit, once per model (and heel flag, and ``only``: the
    body joints wanted, with their ancestors; None for all)."""
    key = ("plan", heels, only)
    if key in model._cache:
        return model._cache[key]
    parents = model.parents
    nj = len(parents)
    nodes = set(range(N_SMPL_BODY))
    skin_joints = np.zeros(0, dtype=np.int64)
    blend_joints = np.zeros(0, dtype=np.int64)
    if heels:
        hv = list(SMPLH_HEEL_VERTICES)
        complete_model(model)
        skin_joints = np.nonzero(np.any(model.weights[hv] != 0, axis=0))[0]
        pd = model.posedirs[hv].reshape(len(hv), 3, nj - 1, 9)
        blend_joints = np.nonzero(np.any(pd != 0, axis=(0, 1, 3)))[0] + 1
        for j in skin_joints:  # a skinning joint needs its whole chain
            while j >= 0 and j not in nodes:
                nodes.add(int(j))
                j = parents[j]
    nodes = sorted(nodes)
    has_child = {int(parents[j]) for j in nodes if j > 0}

    def with_ancestors(js):
        out = set(js)
        for j in js:
            while j > 0:
                j = int(parents[j])
                out.add(j)
        return out

    # Global rotations are composed only where something below needs them: a body joint whose
    # children are all leaves (ankles, neck, elbows) passes R_j @ offset to its parent's
    # rotation instead (a vector, 15 flops, instead of a 3x3 product, 45). The body joints are
    # computed by the same recipe with or without heels, so they are bit-identical.
    body_child = {int(parents[j]) for j in range(1, N_SMPL_BODY)}
    base = with_ancestors({0} | {int(parents[j]) for j in body_child if j > 0})
    rot = sorted(base | with_ancestors({int(j) for j in skin_joints}))
    direct = {j: (j >= N_SMPL_BODY or int(parents[j]) in base) for j in nodes[1:]}
    if only is not None:  # the same recipe on fewer joints: those joints are bit-identical
        nodes = sorted(with_ancestors(set(only)) | {0})
        has_child = {int(parents[j]) for j in nodes if j > 0}
        rot = [j for j in rot if j in nodes]
        direct = {j: direct[j] for j in nodes[1:]}
    local = sorted(has_child | set(rot) | {int(j) for j in blend_joints})  # local rotations
    plan = {
        "nodes": nodes, "rot": rot, "local": local, "direct": direct,
        "skin_joints": skin_joints, "blend_joints": blend_joints,
    }
    model._cache[key] = plan
    return plan


def _rodrigues(aa: np.ndarray) -> np.ndarray:
    """Axis-angle ``(3, N)`` -> rotation matrices ``(3, 3, N)`` (component-major, float32).

    R = cos(t) I + sin(t)/t [r]x + (1-cos(t))/t^2 r r^T with t = |r|; r = 0 gives I.
    Component-major, flat arrays keep every numpy operation one long contiguous loop; callers
    keep N around 20k so the temporaries stay in cache.
    """
    x, y, z = aa[0], aa[1], aa[2]
    xx, yy, zz = x * x, y * y, z * z
    t2 = xx + yy
    t2 += zz
    t = np.sqrt(t2)
    c = np.cos(t)
    a = np.sin(t)
    # Guarded divisions: where t = 0 the products below are 0 anyway (r = 0).
    np.maximum(t, 1e-30, out=t)
    a /= t                                   # sin(t) / t
    np.maximum(t2, 1e-30, out=t2)
    b = 1.0 - c
    b /= t2                                  # (1 - cos(t)) / t^2
    out = np.empty((3, 3) + aa.shape[1:], dtype=aa.dtype)
    np.multiply(b, xx, out=out[0, 0])
    out[0, 0] += c
    np.multiply(b, yy, out=out[1, 1])
    out[1, 1] += c
    np.multiply(b, zz, out=out[2, 2])
    out[2, 2] += c
    bx = b * x
    bxy, bxz = bx * y, bx * z
    b *= y
    b *= z                                   # b y z
    ax, ay = a * x, a * y
    a *= z                                   # a z
    np.subtract(bxy, a, out=out[0, 1])
    np.add(bxy, a, out=out[1, 0])
    np.add(bxz, ay, out=out[0, 2])
    np.subtract(bxz, ay, out=out[2, 0])
    np.subtract(b, ax, out=out[1, 2])
    np.add(b, ax, out=out[2, 1])
    return out


def joints_from_poses(model: BodyModel, poses, trans, betas, *, chunk: int = 2048,
                      only=None) -> np.ndarray:
    """Fast forward kinematics: SMPL-H body joints ``(T, 22, 3)`` float32 in AMASS world
    coordinates (metres, z up), equal to smplx's ``model(...).joints[:, :22]`` to ~1e-6 m.

    ``only``: the body joints the caller needs (e.g. ``contacts.CONTACT_JOINTS``, the pelvis
    and the feet): only they and their ancestors are posed (for those, the legs: 9 of 22
    joints, 7 rotations of 18, under half the time), bit-identical to the full result; the
    rows of the joints not posed are NaN.

    ``poses`` ``(T, 156)`` (or 165 / 66, see the module doc), ``trans`` ``(T, 3)``, ``betas``
    ``(n,)``. The result is a transposed view of a component-major ``(22, 3, T)`` buffer (so
    ``joints[:, j, k]`` is contiguous in time); ``np.ascontiguousarray`` gives C order.
    Frames are processed ``chunk`` at a time: besides the output (264 bytes per frame) the
    working memory is about 3 kB per frame of the chunk.
    :func:`joints_and_heels` adds the heel vertices.
    """
    only = None if only is None else tuple(sorted({int(j) for j in only}))
    if only is not None and not all(0 <= j < N_SMPL_BODY for j in only):
        raise ValueError(f"only must name body joints 0..{N_SMPL_BODY - 1}, got {only}")
    return _forward_kinematics(model, poses, trans, betas, False, chunk, only)[0]


def joints_and_heels(model: BodyModel, poses, trans, betas, *, chunk: int = 2048):
    """:func:`joints_from_poses` plus the heel vertices 3387/6787: (joints ``(T, 22, 3)``,
    heels ``(T, 2, 3)``), float32, both transposed views of component-major buffers.

    Only those two vertices are posed (pose blend shapes) and skinned (linear blend
    skinning); they equal smplx's ``vertices[:, [3387, 6787]]`` to ~1e-6 m. The output takes
    288 bytes per frame, the joints are bit-identical to :func:`joints_from_poses`'s.
    """
    return _forward_kinematics(model, poses, trans, betas, True, chunk)


@dataclass(eq=False)
class _Chain:
    """One sequence's kinematic chain, prepared once for all its chunks (see ``_fk_plan``)."""

    plan: dict
    parents: np.ndarray     # (J,) int64
    rest: np.ndarray        # (J, 3) float64 shaped rest joints
    offsets32: np.ndarray   # (J, 3) float32 rest offset of each joint from its parent
    lidx: dict              # joint -> its row among the local rotations plan["local"]
    gather: np.ndarray      # pose columns of the local rotations: all x, then all y, then z
    pad: bool               # some local joints are absent from the poses: read a zero column
    width: int              # leading pose columns read
    n_posed: int            # joints positioned: the 22 body joints, or all J for the heels


def _chain(model: BodyModel, n_dims: int, b: np.ndarray, heels: bool,
           only: tuple | None = None) -> _Chain:
    cols = _pose_columns(n_dims)
    plan = _fk_plan(model, heels, only)
    parents = model.parents
    rest = model.rest_joints(b)
    offsets = rest.copy()
    offsets[1:] -= rest[parents[1:]]
    local = plan["local"]
    src_cols = cols[local]
    pad = bool(np.any(src_cols < 0))
    gather = np.concatenate([src_cols, src_cols + 1, src_cols + 2])
    if pad:
        gather = np.where(np.tile(src_cols < 0, 3), n_dims, gather)
    return _Chain(plan, parents, rest, offsets.astype(np.float32),
                  {j: i for i, j in enumerate(local)}, gather, pad, int(gather.max()) + 1,
                  len(parents) if heels else N_SMPL_BODY)


def _pose_chunk(ch: _Chain, poses: np.ndarray, body_out: np.ndarray):
    """The chain over one chunk of ``n`` frames, before the translation.

    poses (n, D); body_out (22, 3, n) float32, where the body joints are written when only
    they are posed. Returns positions (n_posed, 3, n), global rotations {joint: (3, 3, n)}
    of the joints in ``plan["rot"]`` and the local rotations (3, 3, n_local, n).
    """
    n = poses.shape[0]
    block = poses[:, :ch.width]
    if ch.pad:
        block = np.concatenate([block, np.zeros((n, 1), dtype=block.dtype)], axis=1)
    aa = np.ascontiguousarray(block[:, ch.gather].T, dtype=np.float32)          # (3 nl, n)
    rl = _rodrigues(aa.reshape(3, -1)).reshape(3, 3, len(ch.plan["local"]), n)
    glob = {0: rl[:, :, ch.lidx[0]]}
    pos = body_out
    if ch.n_posed > N_SMPL_BODY:
        pos = np.concatenate([pos, np.empty((ch.n_posed - N_SMPL_BODY, 3, n), np.float32)])
    pos[0] = ch.offsets32[0][:, None]
    parents, direct, composed = ch.parents, ch.plan["direct"], ch.plan["rot"]
    for j in ch.plan["nodes"][1:]:
        p = parents[j]
        if direct[j]:
            # offset @ G (3, 3, n) -> (3, n): one BLAS matrix-vector product per row.
            np.add(pos[p], np.matmul(ch.offsets32[j], glob[p]), out=pos[j])
        else:  # G_p = G_pp R_p was not composed: G_pp @ (R_p @ offset)
            rv = np.matmul(ch.offsets32[j], rl[:, :, ch.lidx[p]])
            np.add(pos[p], np.einsum("ijt,jt->it", glob[parents[p]], rv), out=pos[j])
        if j in composed:
            glob[j] = np.einsum("ijt,jkt->ikt", glob[p], rl[:, :, ch.lidx[j]])
    return pos, glob, rl


@dataclass(eq=False)
class _HeelSkin:
    """What posing and skinning the two heel vertices needs, once per sequence."""

    skin: np.ndarray      # (k,) joints whose transforms move the heels
    blend: np.ndarray     # (m,) joints whose pose blend shapes move them
    weights: np.ndarray   # (2, k) float32 skinning weights
    pdirs: np.ndarray     # (2, 3, 9m) float32 pose blend shapes
    v_shaped: np.ndarray  # (2, 3) float32 shaped rest vertices
    rest32: np.ndarray    # (J, 3) float32 shaped rest joints


def _heel_skin(model: BodyModel, ch: _Chain, b: np.ndarray) -> _HeelSkin:
    hv = list(SMPLH_HEEL_VERTICES)
    skin, blend = ch.plan["skin_joints"], ch.plan["blend_joints"]
    pcols = (9 * (blend[:, None] - 1) + np.arange(9)).reshape(-1)
    complete_model(model)
    return _HeelSkin(skin, blend, model.weights[hv][:, skin].astype(np.float32),
                     model.posedirs[hv][:, :, pcols].astype(np.float32),
                     model.shaped_vertices(hv, b).astype(np.float32), ch.rest.astype(np.float32))


def _skin_heels(hs: _HeelSkin, ch: _Chain, pos, glob, rl) -> np.ndarray:
    """Heel vertices (2, 3, n) of one chunk, before the translation.

    Linear blend skinning of two vertices: blend the joints' rigid transforms
    A_j = [G_j | p_j - G_j J_j] with the vertices' weights, apply to the posed vertex.
    """
    n = rl.shape[-1]
    eye = np.eye(3, dtype=np.float32)[:, :, None]
    feats = np.concatenate([(rl[:, :, ch.lidx[j]] - eye).reshape(9, n) for j in hs.blend], axis=0) \
        if len(hs.blend) else np.zeros((0, n), dtype=np.float32)
    v_posed = hs.v_shaped[:, :, None] + np.einsum("vkp,pt->vkt", hs.pdirs, feats)      # (2,3,n)
    gs = np.stack([glob[j] for j in hs.skin])                                          # (k,3,3,n)
    ts = np.stack([pos[j] - np.einsum("ijt,j->it", glob[j], hs.rest32[j]) for j in hs.skin])
    m = np.einsum("vk,kijt->vijt", hs.weights, gs)
    tv = np.einsum("vk,kit->vit", hs.weights, ts)
    return np.einsum("vijt,vjt->vit", m, v_posed) + tv


def _forward_kinematics(model: BodyModel, poses, trans, betas, heels: bool, chunk: int,
                        only: tuple | None = None):
    """(joints (T, 22, 3), heel vertices (T, 2, 3) or None when not ``heels``), float32;
    ``only``: see ``joints_from_poses`` (not with ``heels``)."""
    poses = np.asarray(poses)
    trans = np.asarray(trans)
    if poses.ndim != 2:
        raise ValueError(f"poses must be (T, D), got shape {poses.shape}")
    n_frames = poses.shape[0]
    if trans.shape != (n_frames, 3):
        raise ValueError(f"trans must be ({n_frames}, 3), got shape {trans.shape}")
    if chunk < 1:
        raise ValueError("chunk must be >= 1")
    b = _betas(betas, model.num_betas)
    ch = _chain(model, poses.shape[1], b, heels, only)
    hs = _heel_skin(model, ch, b) if heels else None
    # Outputs live component-major, (22, 3, T): every per-chunk operation is then a
    # contiguous loop over time, and the returned (T, 22, 3) arrays are transposed views.
    posed = ch.plan["nodes"] if only is not None else None
    buf = (np.empty if posed is None else np.zeros)((N_SMPL_BODY, 3, n_frames), dtype=np.float32)
    heel_buf = np.empty((2, 3, n_frames), dtype=np.float32) if heels else None
    for a in range(0, n_frames, chunk):
        e = min(n_frames, a + chunk)
        pos, glob, rl = _pose_chunk(ch, poses[a:e], buf[:, :, a:e])
        tr = trans[a:e].T.astype(np.float32)                                  # (3, n)
        if heels:
            np.add(_skin_heels(hs, ch, pos, glob, rl), tr, out=heel_buf[:, :, a:e])
            if ch.n_posed > N_SMPL_BODY:
                buf[:, :, a:e] = pos[:N_SMPL_BODY]
        if posed is None:
            buf[:, :, a:e] += tr
        else:
            for j in posed:
                buf[j, :, a:e] += tr
    if not np.isfinite(buf).all():
        raise ValueError("forward kinematics gave NaN/Inf: poses, trans or betas are not finite")
    if posed is not None:
        buf[[j for j in range(N_SMPL_BODY) if j not in posed]] = np.nan
    return buf.transpose(2, 0, 1), (heel_buf.transpose(2, 0, 1) if heels else None)


# --------------------------------------------------------------------------------------------
# smplx reference
# --------------------------------------------------------------------------------------------

def smplx_layer(path, gender="neutral", num_betas=16):
    """An ``smplx.SMPLH`` module for a model file, loaded the way HuMoR loads AMASS models.

    The AMASS npz has no hand PCA fields, so they are supplied empty (``use_pca=False``,
    ``flat_hand_mean=True``: hand poses are full axis-angle, added to a zero mean), and the
    shape directions are zero-padded to smplx's 300 so that it accepts more than 10 betas
    (smplx caps ``num_betas`` at 10 for any model with fewer than 300 directions). float32.
    """
    import smplx
    from smplx.utils import Struct

    arrays = read_model_arrays(path)
    data = dict(arrays)
    nv = data["v_template"].shape[0]
    data.setdefault("hands_componentsl", np.zeros((0, 45)))
    data.setdefault("hands_componentsr", np.zeros((0, 45)))
    data.setdefault("hands_meanl", np.zeros(45))
    data.setdefault("hands_meanr", np.zeros(45))
    sd = np.asarray(data["shapedirs"], dtype=np.float64)
    full = smplx.SMPLH.SHAPE_SPACE_DIM
    if sd.shape[-1] < full:
        data["shapedirs"] = np.concatenate([sd, np.zeros((nv, 3, full - sd.shape[-1]))], axis=-1)
    num_betas = min(int(num_betas), sd.shape[-1])
    return smplx.SMPLH(
        model_path=str(path), data_struct=Struct(**data), gender=normalise_gender(gender),
        num_betas=num_betas, use_pca=False, flat_hand_mean=True, batch_size=1, ext="npz",
    )


def joints_smplx(layer, poses, trans, betas, *, batch: int = 1024):
    """Reference forward pass through smplx (all vertices skinned), float32, batch by batch.

    Returns ``(T, 22, 3)`` body joints and ``(T, 2, 3)`` heel vertices 3387/6787, float32 numpy.
    """
    import torch

    poses = np.asarray(poses, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    cols = _pose_columns(poses.shape[1])
    n_frames = poses.shape[0]
    full = np.zeros((n_frames, 3 * N_SMPLH_JOINTS))
    for j in range(N_SMPLH_JOINTS):
        if cols[j] >= 0:
            full[:, 3 * j:3 * j + 3] = poses[:, cols[j]:cols[j] + 3]
    b = np.asarray(betas, dtype=np.float64).reshape(-1)[: layer.num_betas]
    bt = torch.zeros((1, layer.num_betas), dtype=torch.float32)
    bt[0, : len(b)] = torch.as_tensor(b, dtype=torch.float32)
    joints = np.empty((n_frames, N_SMPL_BODY, 3), dtype=np.float32)
    heels = np.empty((n_frames, 2, 3), dtype=np.float32)
    hv = list(SMPLH_HEEL_VERTICES)
    with torch.no_grad():
        for a in range(0, n_frames, batch):
            e = min(n_frames, a + batch)
            p = torch.as_tensor(full[a:e], dtype=torch.float32)
            out = layer(betas=bt.expand(e - a, -1), global_orient=p[:, 0:3], body_pose=p[:, 3:66],
                        left_hand_pose=p[:, 66:111], right_hand_pose=p[:, 111:156],
                        transl=torch.as_tensor(trans[a:e], dtype=torch.float32))
            joints[a:e] = out.joints[:, :N_SMPL_BODY].numpy()
            heels[a:e] = out.vertices[:, hv].numpy()
    return joints, heels
