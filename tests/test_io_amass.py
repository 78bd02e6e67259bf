"""AMASS readers and writer: SMPL+H G and SMPL-X G layouts, header-only info, and one
InputError naming the file for every malformed archive."""
import io
import os
import re
import struct
import zipfile

import numpy as np
import pytest

from contactprep.io import InputError, amass


def _arrays(t=20, width=156, n_betas=16, gender="male", fps=100.0, fps_key="mocap_framerate",
            seed=0):
    rng = np.random.default_rng(seed)
    return {"poses": rng.normal(size=(t, width)) * 0.3, "trans": rng.normal(size=(t, 3)),
            "betas": rng.normal(size=n_betas), "gender": np.array(gender),
            fps_key: np.array(fps), "dmpls": np.zeros((t, 8))}


def _npz(path, arrays, compressed=False):
    (np.savez_compressed if compressed else np.savez)(path, **arrays)
    return path


def _raises(path, func, *words):
    with pytest.raises(InputError) as info:
        func(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


BOTH = [amass.sequence_info, amass.read_sequence]


# --- valid ---------------------------------------------------------------------------------

def test_write_sequence_smplh_layout_roundtrip(tmp_path):
    a = _arrays(25, gender="female", fps=120.0)
    path = tmp_path / "CMU" / "01" / "01_01 x_poses.npz"
    assert amass.write_sequence(path, a["poses"], a["trans"], a["betas"], "female", 120) == path
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == ["betas", "dmpls", "gender", "mocap_framerate", "poses", "trans"]
        assert z["dmpls"].shape == (25, 8) and not z["dmpls"].any()
        assert str(z["gender"]) == "female" and float(z["mocap_framerate"]) == 120.0
    seq = amass.read_sequence(path)
    np.testing.assert_array_equal(seq.poses, a["poses"])
    np.testing.assert_array_equal(seq.trans, a["trans"])
    np.testing.assert_array_equal(seq.betas, a["betas"])
    assert (seq.gender, seq.fps, seq.layout, seq.n_frames, seq.num_betas) == \
        ("female", 120.0, "smplh", 25, 16)
    assert seq.poses.dtype == np.float64 and seq.path == str(path)
    info = amass.sequence_info(path)
    assert (info.n_frames, info.fps, info.gender, info.layout, info.num_betas) == \
        (25, 120.0, "female", "smplh", 16)
    assert info.seconds == pytest.approx(25 / 120)
    assert os.listdir(path.parent) == [path.name]  # no temporary left


def test_write_sequence_smplx_layout(tmp_path):
    a = _arrays(12, width=165)
    path = amass.write_sequence(tmp_path / "s_stageii.npz", a["poses"], a["trans"], a["betas"],
                                "neutral", 60.0, layout="smplx")
    with np.load(path, allow_pickle=False) as z:
        assert "mocap_frame_rate" in z.files and "mocap_framerate" not in z.files
        assert str(z["surface_model_type"]) == "smplx" and int(z["num_betas"]) == 16
    seq = amass.read_sequence(path)
    assert (seq.layout, seq.fps, seq.gender, seq.poses.shape) == ("smplx", 60.0, "neutral", (12, 165))


def test_stageii_written_by_hand(tmp_path):
    # SMPL-X G files carry extra members (some pickled); they are never touched.
    a = _arrays(8, width=165, n_betas=10, fps=120.0, fps_key="mocap_frame_rate")
    del a["dmpls"]
    a["markers_latent_vids"] = np.array([{"a": 1}], dtype=object)  # pickled object member
    path = _npz(tmp_path / "x_stageii.npz", a)
    info = amass.sequence_info(path, check_values=True)
    assert (info.layout, info.fps, info.n_frames, info.num_betas) == ("smplx", 120.0, 8, 10)
    assert amass.read_sequence(path).betas.shape == (10,)


@pytest.mark.parametrize("gender,expected", [
    (b"male", "male"), (b"female", "female"), ("Male", "male"), ("FEMALE", "female"),
    ("neutral", "neutral"), (np.array([b"female"]), "female"), (" male ", "male"),
])
def test_gender_bytes_or_str_any_case(tmp_path, gender, expected):
    a = _arrays(5)
    a["gender"] = np.array(gender)
    path = _npz(tmp_path / "g_poses.npz", a)
    assert amass.sequence_info(path).gender == expected
    assert amass.read_sequence(path).gender == expected


@pytest.mark.parametrize("n_betas", [10, 16, 300])
def test_any_betas_length_recorded(tmp_path, n_betas):
    path = _npz(tmp_path / "b_poses.npz", _arrays(5, n_betas=n_betas))
    assert amass.sequence_info(path).num_betas == n_betas
    assert amass.read_sequence(path).betas.shape == (n_betas,)


def test_batch_axis_betas_and_integer_fps(tmp_path):
    a = _arrays(5)
    a["betas"] = a["betas"][None]
    a["mocap_framerate"] = np.array(120)
    path = _npz(tmp_path / "i_poses.npz", a)
    seq = amass.read_sequence(path)
    assert seq.betas.shape == (16,) and seq.fps == 120.0


def test_compressed_npz_and_float32(tmp_path):
    a = _arrays(9)
    a["poses"] = a["poses"].astype(np.float32)
    path = _npz(tmp_path / "c_poses.npz", a, compressed=True)
    seq = amass.read_sequence(path)
    assert seq.poses.dtype == np.float64
    np.testing.assert_array_equal(seq.poses, a["poses"].astype(np.float64))
    assert amass.sequence_info(path, check_values=True).n_frames == 9


def test_fortran_order_poses(tmp_path):
    a = _arrays(7)
    a["poses"] = np.asfortranarray(a["poses"])
    path = _npz(tmp_path / "f_poses.npz", a)
    np.testing.assert_array_equal(amass.read_sequence(path).poses, a["poses"])


def test_sequence_info_never_reads_the_pose_data(tmp_path, monkeypatch):
    path = _npz(tmp_path / "h_poses.npz", _arrays(40))
    read = []
    real = amass._read_member
    monkeypatch.setattr(amass, "_read_member", lambda zf, p, k: read.append(k) or real(zf, p, k))
    monkeypatch.setattr(amass, "_stream_finite", lambda *a: pytest.fail("poses streamed"))
    assert amass.sequence_info(path).n_frames == 40
    assert "poses" not in read and set(read) == {"mocap_framerate", "gender", "betas", "trans"}


def test_header_declaring_huge_array_refused_before_allocation(tmp_path):
    path = tmp_path / "huge_poses.npz"
    a = _arrays(5)
    with zipfile.ZipFile(path, "w") as zf:
        for key, arr in a.items():
            buf = io.BytesIO()
            if key == "poses":  # header claims 10^9 frames, data holds 5
                np.lib.format.write_array_header_1_0(
                    buf, {"descr": "<f8", "fortran_order": False, "shape": (10**9, 156)})
                buf.write(arr.tobytes())
            else:
                np.lib.format.write_array(buf, arr, allow_pickle=False)
            zf.writestr(f"{key}.npy", buf.getvalue())
    for func in BOTH:
        _raises(path, func, "'poses'", "declares", "corrupt")


# --- invalid -------------------------------------------------------------------------------

@pytest.mark.parametrize("key", ["poses", "trans", "betas", "gender"])
def test_missing_key(tmp_path, key):
    a = _arrays(5)
    del a[key]
    path = _npz(tmp_path / "m_poses.npz", a)
    for func in BOTH:
        _raises(path, func, f"missing key '{key}'")


def test_missing_frame_rate(tmp_path):
    a = _arrays(5)
    del a["mocap_framerate"]
    path = _npz(tmp_path / "m_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "missing frame rate key")


@pytest.mark.parametrize("width,words", [
    (72, ["width 72", "plain SMPL"]), (63, ["width 63"]), (159, ["width 159"]),
])
def test_wrong_pose_width(tmp_path, width, words):
    path = _npz(tmp_path / "w_poses.npz", _arrays(5, width=width))
    for func in BOTH:
        _raises(path, func, *words, "156", "165")


def test_wrong_pose_rank_and_dtype(tmp_path):
    a = _arrays(5)
    a["poses"] = a["poses"].reshape(-1)
    path = _npz(tmp_path / "r_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'poses' has shape (780,)")
    a = _arrays(5)
    a["poses"] = np.zeros((5, 156), dtype=np.int64)
    path = _npz(tmp_path / "d_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'poses' has dtype int64")


@pytest.mark.parametrize("shape", [(19, 3), (20, 2), (20,)])
def test_trans_shape_must_follow_poses(tmp_path, shape):
    a = _arrays(20)
    a["trans"] = np.zeros(shape)
    path = _npz(tmp_path / "t_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'trans' has shape", "expected (20, 3)")


@pytest.mark.parametrize("t", [0, 1])
def test_fewer_than_two_frames(tmp_path, t):
    path = _npz(tmp_path / "s_poses.npz", _arrays(t))
    for func in BOTH:
        _raises(path, func, f"{t} frame(s)", "at least 2")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_poses(tmp_path, bad):
    a = _arrays(30)
    a["poses"][17, 40] = bad
    path = _npz(tmp_path / "n_poses.npz", a)
    _raises(path, amass.read_sequence, "'poses' contains NaN or Inf", "frame 17")
    _raises(path, lambda p: amass.sequence_info(p, check_values=True), "'poses' contains NaN")
    assert amass.sequence_info(path).n_frames == 30  # header-only mode does not look


def test_non_finite_trans_and_betas(tmp_path):
    a = _arrays(10)
    a["trans"][3, 1] = np.nan
    path = _npz(tmp_path / "t_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'trans' contains NaN or Inf")
    a = _arrays(10)
    a["betas"][2] = np.inf
    path = _npz(tmp_path / "b_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'betas' contains NaN or Inf")


@pytest.mark.parametrize("fps", [0.0, -30.0, np.nan, np.inf, 1000.5, 1e9])
def test_bad_frame_rate(tmp_path, fps):
    path = _npz(tmp_path / "f_poses.npz", _arrays(5, fps=fps))
    for func in BOTH:
        _raises(path, func, "frame rate mocap_framerate=", "not in (0, 1000]")


def test_frame_rate_not_a_number(tmp_path):
    a = _arrays(5)
    a["mocap_framerate"] = np.array("100")
    path = _npz(tmp_path / "f_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'mocap_framerate' is <U3", "expected a number")
    a["mocap_framerate"] = np.array([100.0, 120.0])
    path = _npz(tmp_path / "f2_poses.npz", a)
    _raises(path, amass.sequence_info, "expected a number")


@pytest.mark.parametrize("gender", ["alien", "", "m", b"unknown"])
def test_unknown_gender(tmp_path, gender):
    a = _arrays(5)
    a["gender"] = np.array(gender)
    path = _npz(tmp_path / "g_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "unknown gender")


def test_gender_not_a_string(tmp_path):
    a = _arrays(5)
    a["gender"] = np.array(1)
    path = _npz(tmp_path / "g_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'gender' is int64", "expected a string")


def test_pickled_member_refused(tmp_path):
    a = _arrays(5)
    a["gender"] = np.array(["male"], dtype=object)  # np.savez pickles object arrays
    path = _npz(tmp_path / "p_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'gender' holds Python objects (pickle)")


def test_bad_betas_shape(tmp_path):
    a = _arrays(5)
    a["betas"] = np.zeros((3, 16))
    path = _npz(tmp_path / "b_poses.npz", a)
    for func in BOTH:
        _raises(path, func, "'betas'", "expected a 1-D numeric array")


def test_truncated_npz(tmp_path):
    full = _npz(tmp_path / "full_poses.npz", _arrays(50))
    data = full.read_bytes()
    for cut in (len(data) // 2, len(data) - 30, 100):
        path = tmp_path / f"cut{cut}_poses.npz"
        path.write_bytes(data[:cut])
        for func in BOTH:
            _raises(path, func, "truncated or corrupt")


def test_corrupt_compressed_data(tmp_path):
    path = _npz(tmp_path / "z_poses.npz", _arrays(200), compressed=True)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("poses.npy")
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        size = info.compress_size
    data = bytearray(path.read_bytes())
    for i in range(start + size // 2, start + size // 2 + 64):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    # the poses bytes are compressed: their header survives, their data does not
    assert amass.sequence_info(path).n_frames == 200
    _raises(path, amass.read_sequence, "'poses'")
    _raises(path, lambda p: amass.sequence_info(p, check_values=True), "'poses'")


def test_not_an_npz(tmp_path):
    path = tmp_path / "junk_poses.npz"
    path.write_bytes(b"this is not a zip archive at all" * 10)
    for func in BOTH:
        _raises(path, func, "not a valid .npz")
    npy = tmp_path / "arr_poses.npz"
    np.save(npy.with_suffix(".npy"), np.zeros((3, 156)))
    os.replace(npy.with_suffix(".npy"), npy)
    for func in BOTH:
        _raises(npy, func, "not a valid .npz")
    for func in BOTH:
        _raises(tmp_path / "absent_poses.npz", func, "file not found")
    (tmp_path / "dir_poses.npz").mkdir()
    for func in BOTH:
        _raises(tmp_path / "dir_poses.npz", func, "directory")


# --- writer arguments ----------------------------------------------------------------------

def test_write_sequence_rejects_bad_arguments(tmp_path):
    a = _arrays(5)
    p = tmp_path / "x_poses.npz"
    with pytest.raises(ValueError, match=r"\(T, 156\)"):
        amass.write_sequence(p, a["poses"][:, :72], a["trans"], a["betas"], "male", 100)
    with pytest.raises(ValueError, match=r"\(T, 165\)"):
        amass.write_sequence(p, a["poses"], a["trans"], a["betas"], "male", 100, layout="smplx")
    with pytest.raises(ValueError, match="trans"):
        amass.write_sequence(p, a["poses"], a["trans"][:4], a["betas"], "male", 100)
    with pytest.raises(ValueError, match="gender"):
        amass.write_sequence(p, a["poses"], a["trans"], a["betas"], "robot", 100)
    with pytest.raises(ValueError, match="layout"):
        amass.write_sequence(p, a["poses"], a["trans"], a["betas"], "male", 100, layout="smpl")
    assert os.listdir(tmp_path) == []


def test_write_sequence_keeps_nans_for_fault_files(tmp_path):
    a = _arrays(6)
    a["poses"][2, 5] = np.nan
    path = amass.write_sequence(tmp_path / "n_poses.npz", a["poses"], a["trans"], a["betas"],
                                b"male", 100)
    _raises(path, amass.read_sequence, "NaN")


@pytest.mark.parametrize("arr", [
    np.zeros((156, 3)), np.zeros(5), np.array(3.0), np.zeros((2, 3, 4), dtype=np.float32),
    np.asfortranarray(np.zeros((3, 4))), np.array("male"), np.array(b"female"), np.zeros((0, 3)),
    np.zeros((7,), dtype=np.int64), np.array([True]), np.zeros((2, 2), dtype=">f8"),
    np.zeros((3,), dtype=[("a", "<f4")]), np.zeros((2,), dtype="<U1000")],
    ids=lambda a: f"{a.dtype}{a.shape}")
def test_npy_header_fast_path_reads_what_numpy_reads(arr):
    """The regex parser of np.save's headers gives numpy's (shape, fortran, dtype) and leaves
    the stream at the same place; headers it does not know go to numpy's own parser."""
    buf = io.BytesIO()
    np.save(buf, arr)
    ours, theirs = io.BytesIO(buf.getvalue()), io.BytesIO(buf.getvalue())
    np.lib.format.read_magic(ours)
    np.lib.format.read_magic(theirs)
    assert amass._header_1_0(ours) == np.lib.format.read_array_header_1_0(theirs)
    assert ours.tell() == theirs.tell()


# --- read_sequence's direct path against the zipfile path -----------------------------------

def _outcome(path, direct: bool, monkeypatch):
    monkeypatch.setattr(amass, "_DIRECT", direct)
    try:
        s = amass.read_sequence(path)
    except InputError as err:  # numpy's header errors may name an object's address
        return ("error", re.sub(r" at 0x[0-9a-f]+", "", str(err)))
    return (s.path, s.gender, s.stored_gender, s.fps, s.layout,
            *((a.dtype.str, a.shape, a.flags.writeable, a.tobytes()) for a in (s.poses, s.trans, s.betas)))


VARIANTS = ["smplh", "smplx", "float32-fortran-bytes", "batch-betas"]


@pytest.mark.skipif(not amass._DIRECT, reason="no os.pread/os.preadv on this platform")
@pytest.mark.parametrize("variant", VARIANTS)
def test_direct_path_reads_what_zipfile_reads_under_every_byte_damage(tmp_path, monkeypatch, variant):
    """For a valid archive and for each one-byte change of it (every third position, the
    low and the high bit) and each truncation, read_sequence answers exactly as through zipfile: the same values,
    or the same error (the direct path hands every oddity back to the zipfile path)."""
    a = _arrays(2, width=165 if variant == "smplx" else 156, n_betas=10,
                fps_key="mocap_frame_rate" if variant == "smplx" else "mocap_framerate")
    if variant == "float32-fortran-bytes":
        a["poses"] = np.asfortranarray(a["poses"].astype(np.float32))
        a["gender"] = np.array(b"Female")
    if variant == "batch-betas":
        a["betas"] = a["betas"][None]
    path = _npz(tmp_path / "v_poses.npz", a)
    good = path.read_bytes()
    assert amass._read_sequence_direct(path) is not None  # the plain archive goes direct
    monkeypatch.setattr(amass, "_read_sequence_direct", counted := _count(amass._read_sequence_direct))
    cases = [good] + [good[:cut] for cut in range(0, len(good), 7)]
    first = VARIANTS.index(variant) % 3  # each layout from another offset
    cases += [good[:i] + bytes([good[i] ^ x]) + good[i + 1:]
              for i in range(first, len(good), 3) for x in (1, 0x80)]
    for data in cases:
        path.write_bytes(data)
        assert _outcome(path, True, monkeypatch) == _outcome(path, False, monkeypatch)
    # damage to bytes neither path reads (dmpls, timestamps) still goes direct
    assert counted.hits == len(cases) and counted.returned > len(cases) // 20


def _count(func):
    def wrapper(*args):
        wrapper.hits += 1
        out = func(*args)
        wrapper.returned += out is not None
        return out
    wrapper.hits = wrapper.returned = 0
    return wrapper


# ---------------------------------------------------------------- edges a wrong version passed
def test_a_frame_rate_of_exactly_the_maximum_is_accepted(tmp_path):
    path = _npz(tmp_path / "f_poses.npz", _arrays(5, fps=1000.0))
    for func in BOTH:
        assert func(path).fps == 1000.0


def _npy(arr, shape=None):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": np.lib.format.dtype_to_descr(arr.dtype), "fortran_order": False,
              "shape": tuple(arr.shape if shape is None else shape)})
    buf.write(arr.tobytes())
    return buf.getvalue()


def _zip(path, arrays, overrides=(), method=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", method) as zf:
        for key, arr in arrays.items():
            zf.writestr(f"{key}.npy", overrides[key] if key in overrides else _npy(np.asarray(arr)))
    return path


def test_a_header_declaring_one_value_more_than_the_member_holds_is_refused(tmp_path):
    """16 betas stored, 17 declared: 8 bytes short, fewer than the header's own length."""
    a = _arrays(5)
    path = _zip(tmp_path / "b_poses.npz", a, {"betas": _npy(a["betas"], shape=(17,))})
    for func in BOTH:
        _raises(path, func, "'betas': header declares", "corrupt")


def _patch_central(path, name, field, value):
    """Set a size of member ``name`` in the central directory only (``field``: 20 for the
    compressed size, 24 for the uncompressed one: offsets in a central directory entry)."""
    data = bytearray(path.read_bytes())
    eocd = data.rfind(b"PK\x05\x06")
    at = struct.unpack_from("<I", data, eocd + 16)[0]  # the central directory's offset
    while data[at:at + 4] == b"PK\x01\x02":
        n_name, n_extra, n_comment = struct.unpack_from("<HHH", data, at + 28)
        if data[at + 46: at + 46 + n_name] == name.encode():
            struct.pack_into("<I", data, at + field, value)
            path.write_bytes(bytes(data))
            return
        at += 46 + n_name + n_extra + n_comment
    raise AssertionError(f"{name} not in the central directory")


def test_a_stored_entry_with_two_sizes_is_refused(tmp_path):
    path = _zip(tmp_path / "s_poses.npz", _arrays(5))
    with zipfile.ZipFile(path) as zf:
        size = zf.getinfo("betas.npy").file_size
    _patch_central(path, "betas.npy", 24, size + 8)
    for func in BOTH:
        _raises(path, func, "'betas': stored zip entry with two different sizes")


def test_a_deflated_entry_claiming_more_than_deflate_can_give_is_refused(tmp_path):
    path = _zip(tmp_path / "d_poses.npz", _arrays(5), method=zipfile.ZIP_DEFLATED)
    _patch_central(path, "betas.npy", 24, 0x7FFFFFFF)
    for func in BOTH:
        _raises(path, func, "'betas': the zip entry claims", "deflate cannot")


def test_nan_poses_after_the_first_chunk_are_found(tmp_path):
    """4000 frames x 156 float64 = 4.99 MB: more than one 4 MiB chunk of the stream."""
    a = _arrays(4000)
    a["poses"][-1, 100] = np.nan
    path = _npz(tmp_path / "n_poses.npz", a)
    _raises(path, lambda p: amass.sequence_info(p, check_values=True), "'poses' contains NaN")
    assert amass.sequence_info(path).n_frames == 4000  # headers only: not looked at


def test_an_entry_reaching_past_the_end_of_the_file_is_refused(tmp_path):
    """A compressed size smaller than the file, but that starts late enough to end past it."""
    path = _zip(tmp_path / "e_poses.npz", _arrays(5), method=zipfile.ZIP_DEFLATED)
    size = path.stat().st_size
    _patch_central(path, "betas.npy", 20, size - 10)
    for func in BOTH:
        _raises(path, func, f"'betas': the zip entry claims {size - 10} bytes but the file "
                            f"holds {size}")
