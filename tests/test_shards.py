"""HDF5 shards: round trip, schema, determinism, index speed, damage detection, locks."""
import json
import math
import os
import pickle
import subprocess
import sys
import textwrap
import time
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from contactprep import open_shards, skeletons
from contactprep.io import InputError
from contactprep.io import shard_codec as C
from contactprep.io import shard_reader
from contactprep.io import shard_schema as SS
from contactprep.io import shards as S
from contactprep.io.shard_index import scan_shard

CONFIG = {"preset": "humor", "heel": "ankle", "contact_speed_thresh": 0.005}


def make_record(i, t, rng):
    return S.ShardRecord(
        id=f"{i:05d}",
        mmm_joints=(rng.normal(size=(t, 21, 3)) * 300).astype(np.float32),
        contacts=(rng.random((t, 4)) < 0.5).astype(np.uint8),
        foot_heights=rng.random((t, 4)).astype(np.float32),
        texts=["a person walks forward", "ünïcødé — “quotes”"][: i % 3],
        attrs={"amass_path": f"KIT/{i}/x_poses.npz", "amass_fps": 100.0 + i, "amass_frames": t,
               "n_frames": t, "floor_height": -0.01 * i, "discard": bool(i % 2),
               "split": ("train", "val", "test", "-")[i % 4], "gtest": i % 4 == 2 and i % 8 == 2,
               "status": "matched" if i % 5 else "matched_resampled",
               "extra_int": np.int32(i), "extra_flag": np.bool_(True)},
    )


@pytest.fixture
def records():
    rng = np.random.default_rng(7)
    # lengths straddle the 2048-frame chunk: 1, 2047, 2048, 2049, 4100 frames
    lengths = [1, 5, 2047, 2048, 2049, 4100, 17, 300]
    return [make_record(i, t, rng) for i, t in enumerate(lengths)]


def test_round_trip(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:5], CONFIG)
    S.write_shard(tmp_path / "shard-00001.h5", records[5:], CONFIG)
    ss = open_shards(tmp_path)
    assert ss.ids == [r.id for r in records]
    assert len(ss) == 8 and "00003" in ss and "99999" not in ss and 3 not in ss
    assert ss.config == CONFIG
    for r in records:
        got = ss[r.id]
        assert got.id == r.id
        assert got.mmm_joints.dtype == np.float32 and got.mmm_joints.shape == (r.n_frames, 21, 3)
        assert got.contacts.dtype == np.uint8 and got.foot_heights.dtype == np.float32
        np.testing.assert_array_equal(got.mmm_joints, r.mmm_joints)
        np.testing.assert_array_equal(got.contacts, r.contacts)
        np.testing.assert_array_equal(got.foot_heights, r.foot_heights)
        assert got.texts == r.texts
        want = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in r.attrs.items()}
        assert got.attrs == want
        assert {type(v) for v in got.attrs.values()} <= {str, int, float, bool}
        assert type(got.attrs["discard"]) is bool and type(got.attrs["n_frames"]) is int
    with pytest.raises(KeyError):
        ss["99999"]
    assert ss.split("train") == ["00000", "00004"]
    assert ss.split("val") == ["00001", "00005"]
    assert ss.split("test") == ["00002", "00006"]
    assert ss.split("gtest") == ["00002"]
    with pytest.raises(ValueError, match="unknown split"):
        ss.split("dev")
    assert ss.info("00005") == {"split": "val", "gtest": False, "n_frames": 4100,
                                "discard": True, "status": "matched_resampled",
                                "shard": "shard-00001.h5"}
    assert ss.n_frames == sum(r.n_frames for r in records)
    ss.close()


FEET = S.FootTables(skeletons.FOOT_JOINTS, skeletons.FOOT_MMM_INDICES, skeletons.FOOT_SMPL_INDICES)


def test_file_schema(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records, CONFIG, feet=FEET)
    with h5py.File(tmp_path / "shard-00000.h5", "r") as f:
        assert f.attrs["schema"] == "contactprep-shards"
        assert int(f.attrs["schema_version"]) == 3
        assert list(f.attrs["foot_joints"]) == list(skeletons.FOOT_JOINTS)
        assert list(f.attrs["foot_mmm_indices"]) == list(skeletons.FOOT_MMM_INDICES)
        assert json.loads(f.attrs["config"]) == CONFIG
        assert isinstance(f.attrs["contactprep_version"], str)
        assert int(f.attrs["n_records"]) == len(records)
        assert sorted(f) == ["attrs", "contacts", "foot_heights", "ids", "mmm_joints",
                             "offsets", "texts"]
        assert f["ids"].asstr()[()].tolist() == [r.id for r in records]
        lengths = [r.n_frames for r in records]
        assert f["offsets"][()].tolist() == np.concatenate([[0], np.cumsum(lengths)]).tolist()
        assert f["offsets"].dtype == np.int64
        frames = sum(lengths)
        for name, shape in (("mmm_joints", (frames, 21, 3)), ("contacts", (frames, 4)),
                            ("foot_heights", (frames, 4))):
            d = f[name]
            assert d.shape == shape and d.chunks[0] == 2048
            assert d.compression == "gzip" and d.shuffle
        for i, r in enumerate(records):
            assert json.loads(f["texts"].asstr()[i]) == r.texts
            attrs = json.loads(f["attrs"].asstr()[i])
            assert set(S.REQUIRED_ATTRS) <= set(attrs) and attrs["n_frames"] == lengths[i]
            assert attrs["extra_int"] == i and attrs["extra_flag"] is True
    # the file format's array shapes are the skeletons' (io may not import skeletons)
    from contactprep.io import shard_schema
    assert (shard_schema.N_MMM, shard_schema.N_SMPL_BODY, shard_schema.N_FEET) == (
        skeletons.N_MMM, skeletons.N_SMPL_BODY, len(skeletons.FOOT_JOINTS))
    # without foot tables from its caller the writer stores none (it keeps no copy of them)
    S.write_shard(tmp_path / "bare" / "shard-00000.h5", records[:1], CONFIG)
    with h5py.File(tmp_path / "bare" / "shard-00000.h5", "r") as f:
        assert not {"foot_joints", "foot_mmm_indices", "foot_smpl_indices"} & set(f.attrs)


def test_the_schema_docstrings_h5py_reader(tmp_path, records):
    """The few h5py lines of ``io.shard_schema``'s docstring read a record as the library does."""
    S.write_shard(tmp_path / "shard-00000.h5", records, CONFIG)
    r = records[4]  # 2049 frames, starting inside the first chunk and ending in the third
    with h5py.File(tmp_path / "shard-00000.h5") as f:
        i = list(f["ids"].asstr()[()]).index(r.id)
        a, b = f["offsets"][i:i + 2]
        joints, texts = f["mmm_joints"][a:b], json.loads(f["texts"].asstr()[i])
    assert a == 1 + 5 + 2047 + 2048 and b - a == 2049
    np.testing.assert_array_equal(joints, r.mmm_joints)
    assert texts == r.texts


def test_direct_chunks_equal_hdf5_filters(tmp_path, records):
    """The writer's own compression stores what HDF5's shuffle+deflate pipeline stores."""
    S.write_shard(tmp_path / "shard-00000.h5", records[:6], CONFIG)  # 10250 frames: 6 chunks
    ref = tmp_path / "ref.h5"
    with h5py.File(ref, "w") as f:
        for name in ("mmm_joints", "contacts"):
            data = np.concatenate([getattr(r, name) for r in records[:6]])
            f.create_dataset(name, data=data, chunks=(2048,) + data.shape[1:],
                             compression="gzip", compression_opts=S.GZIP_LEVEL, shuffle=True)
    with h5py.File(tmp_path / "shard-00000.h5", "r") as a, h5py.File(ref, "r") as b:
        for name, nd in (("mmm_joints", 3), ("contacts", 2)):
            da, db = a[name], b[name]
            assert da.id.get_create_plist().get_nfilters() == 2  # shuffle, deflate: standard
            assert da.id.get_num_chunks() == db.id.get_num_chunks() == 6
            for t in range(0, 10250, 2048):
                off = (t,) + (0,) * (nd - 1)
                mask_a, ours = da.id.read_direct_chunk(off)
                mask_b, theirs = db.id.read_direct_chunk(off)
                assert mask_a == mask_b == 0
                # same shuffled, padded chunk inside the deflate stream
                assert zlib.decompress(ours) == zlib.decompress(theirs)
                if name == "contacts":  # same zlib settings there: the very same bytes
                    assert ours == theirs


def write_grouped_v1(path, records, config):
    """A shard as contactprep wrote it before version 3 (one group per record), with h5py's
    own calls, from the version-1 layout: the reader must still read these folders."""
    with h5py.File(path, "w") as f:
        f.attrs["schema"] = "contactprep-shards"
        f.attrs["schema_version"] = np.int64(1)
        f.attrs["contactprep_version"] = "0.1.0"
        f.attrs.create("config", json.dumps(config, sort_keys=True), dtype=S._STR)
        f.attrs["n_records"] = np.int64(len(records))
        for r in records:
            g = f.create_group(r.id)
            for name in ("mmm_joints", "contacts", "foot_heights"):
                data = getattr(r, name)
                g.create_dataset(name, data=data, chunks=(min(len(data), 2048),) + data.shape[1:],
                                 **S.HDF5_FILTERS)
            g.create_dataset("texts", data=np.array(r.texts, dtype=object).reshape(len(r.texts)),
                             dtype=S._STR)
            for k, v in S.check_record(r).attrs.items():
                g.attrs[k] = np.array(v, dtype=S._STR) if isinstance(v, str) else v


def test_version_1_folders_are_still_read(tmp_path, records):
    """A folder of grouped (version 1) shards opens, scans and reads record by record as
    before, beside a version-3 shard written into it later."""
    write_grouped_v1(tmp_path / "shard-00000.h5", records[:5], CONFIG)
    entry = S.scan_shard(tmp_path / "shard-00000.h5")
    assert sorted(entry["records"]) == [r.id for r in records[:5]]
    assert entry["n_frames"] == sum(r.n_frames for r in records[:5])
    S.write_index(tmp_path, CONFIG, {"shard-00000.h5": entry})
    S.write_shard(tmp_path / "shard-00001.h5", records[5:], CONFIG)
    for ss in (open_shards(tmp_path), S.ShardSet(tmp_path, S.ShardIndex.scan(tmp_path))):
        assert ss.ids == [r.id for r in records]
        for r in records:
            got = ss[r.id]
            for name in ("mmm_joints", "contacts", "foot_heights"):
                np.testing.assert_array_equal(getattr(got, name), getattr(r, name))
            assert got.texts == r.texts and got.attrs == S.check_record(r).attrs


def test_deterministic_bytes(tmp_path, records):
    a, b = tmp_path / "a", tmp_path / "b"
    S.write_shard(a / "shard-00000.h5", records, CONFIG)
    time.sleep(1.1)  # HDF5 timestamps have 1 s resolution: none may be stored
    S.write_shard(b / "shard-00000.h5", records[::-1], CONFIG)  # order given does not matter
    assert (a / "shard-00000.h5").read_bytes() == (b / "shard-00000.h5").read_bytes()
    assert (a / "index.json").read_bytes() == (b / "index.json").read_bytes()


def test_index_of_4000_ids_opens_without_reading_shards(tmp_path, monkeypatch):
    """Opening a 4000-id folder reads index.json only: ids and splits open no shard file,
    and reading a record opens just its own shard (once). (How long that takes is a
    benchmark's business, not a test's.)"""
    rng = np.random.default_rng(1)
    recs = [make_record(i, 2, rng) for i in range(4000)]
    entries = {}
    for s in range(0, 4000, 1000):  # 4 shard files, index written once (fast to build)
        name = f"shard-{s // 1000:05d}.h5"
        entries[name] = S.write_shard_file(tmp_path / name, recs[s:s + 1000], CONFIG)
    S.write_index(tmp_path, CONFIG, entries)
    opened = []
    real = shard_reader.open_shard_file
    monkeypatch.setattr(shard_reader, "open_shard_file",
                        lambda path: opened.append(Path(path).name) or real(path))
    ss = open_shards(tmp_path)
    ids, train = ss.ids, ss.split("train")
    assert len(ids) == 4000 and len(train) == 1000 and opened == []
    first, last = ss["00000"], ss["03999"]
    np.testing.assert_array_equal(last.mmm_joints, recs[3999].mmm_joints)
    assert first.id == "00000" and ss["00001"].id == "00001"
    assert opened == ["shard-00000.h5", "shard-00003.h5"]


def test_a_column_of_the_wrong_length_is_refused(tmp_path, records):
    """A version-3 file whose contacts (or foot heights) are shorter than its joints, or
    missing, is refused by name (opening a record and scanning), never read as short data."""
    for name in ("contacts", "foot_heights"):
        for cut in (True, False):
            d = tmp_path / f"{name}-{cut}"
            S.write_shard(d / "shard-00000.h5", records[:3], CONFIG)
            with h5py.File(d / "shard-00000.h5", "r+") as f:
                data = f[name][()]
                del f[name]
                if cut:
                    f.create_dataset(name, data=data[:-50])
            (d / "index.json").unlink()  # the edit changed the file's bytes: scan it instead
            with pytest.raises(InputError, match=rf"shard-00000\.h5.*{name}"):
                S.scan_shard(d / "shard-00000.h5")
            ss = S.ShardSet(d, S.ShardIndex.from_entries(CONFIG, {"shard-00000.h5": {
                "size": 0, "sha256": "", "n_records": 3, "n_frames": 0,
                "records": {r.id: {k: r.attrs[k] for k in ("split", "gtest", "n_frames",
                                                            "discard", "status")}
                            for r in records[:3]}}}))
            with pytest.raises(InputError, match=rf"shard-00000\.h5.*{name}"):
                ss[records[2].id]


def test_non_finite_attributes_are_refused(tmp_path, records):
    """Attributes are stored as JSON, which has no NaN or infinity: refused, naming the id."""
    r = records[1]
    bad = S.ShardRecord(r.id, r.mmm_joints, r.contacts, r.foot_heights, r.texts,
                        dict(r.attrs, floor_height=float("nan"), extra=float("inf")))
    with pytest.raises(ValueError,
                       match=r"00001: attrs \['extra', 'floor_height'\] are not finite"):
        S.write_shard(tmp_path / "shard-00000.h5", [bad], CONFIG)
    assert not list(tmp_path.glob("shard-*"))


def test_what_a_shard_cannot_hold_is_refused_per_record(records):
    """A lone surrogate in a description (valid JSON: "\\ud800") and NaN joints are refused by
    check_record, naming the id, so label records that motion's error and writes the rest
    instead of failing when the whole shard is written."""
    r = records[1]
    texts = S.ShardRecord(r.id, r.mmm_joints, r.contacts, r.foot_heights,
                          ["fine", "a person walks \ud800 forward"], dict(r.attrs))
    with pytest.raises(ValueError, match=r"'00001': text 1 is not valid Unicode \(a lone surrogate at character 15\)"):
        S.check_record(texts)
    joints = r.mmm_joints.copy()
    joints[3, 2, 1] = np.nan
    with pytest.raises(ValueError, match="00001: mmm_joints and foot_heights must be finite"):
        S.check_record(S.ShardRecord(r.id, joints, r.contacts, r.foot_heights, r.texts, dict(r.attrs)))
    assert S.check_record(r).texts == r.texts
    with pytest.raises(ValueError, match="00001: attr 'split' is 'training', not one of"):
        S.check_record(S.ShardRecord(r.id, r.mmm_joints, r.contacts, r.foot_heights, r.texts,
                                     dict(r.attrs, split="training")))


def test_truncated_and_corrupt_shards(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:4], CONFIG)
    S.write_shard(tmp_path / "shard-00001.h5", records[4:], CONFIG)
    p = tmp_path / "shard-00001.h5"
    data = p.read_bytes()
    # truncated: caught at open from the recorded size, message names the file
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"shard-00001\.h5.*truncated"):
        open_shards(tmp_path)
    # truncated and the index gone: HDF5 itself refuses, still naming the file
    idx = (tmp_path / "index.json").read_bytes()
    (tmp_path / "index.json").unlink()
    with pytest.raises(InputError, match=r"shard-00001\.h5.*truncated or corrupt"):
        open_shards(tmp_path)
    (tmp_path / "index.json").write_bytes(idx)
    # same size, bytes altered inside a compressed chunk: reading it fails with InputError
    with h5py.File(tmp_path / "shard-00000.h5", "r") as f:
        # the second chunk (frames 2048-4095): the end of record 00002 and most of 00003
        offset = f["mmm_joints"].id.get_chunk_info(1).byte_offset
    p.write_bytes(data)
    q = tmp_path / "shard-00000.h5"
    raw = bytearray(q.read_bytes())
    raw[offset + 100: offset + 140] = bytes(40)
    q.write_bytes(bytes(raw))
    ss = open_shards(tmp_path)
    np.testing.assert_array_equal(ss["00001"].contacts, records[1].contacts)  # others fine
    with pytest.raises(InputError, match=r"shard-00000\.h5.*00002"):
        ss["00002"]
    with pytest.raises(InputError, match=r"shard-00000\.h5"):
        S.scan_shard(q)
    assert S.scan_shard(p)["n_records"] == 4
    # missing shard, broken index
    p.unlink()
    with pytest.raises(InputError, match=r"shard-00001\.h5.*missing"):
        open_shards(tmp_path)
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(InputError, match=r"index\.json.*invalid JSON"):
        open_shards(tmp_path)
    with pytest.raises(InputError, match="shard folder not found"):
        open_shards(tmp_path / "nope")


def test_partial_files_are_never_shards(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:2], CONFIG)
    # what a killed writer leaves: a half file under the temporary name
    (tmp_path / "shard-00001.h5.partial").write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    assert [p.name for p in S.shard_files(tmp_path)] == ["shard-00000.h5"]
    assert open_shards(tmp_path).ids == ["00000", "00001"]


def test_without_index_scans(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:3], CONFIG, update_index=False)
    S.write_shard(tmp_path / "shard-p1of2-00000.h5", records[3:], CONFIG, update_index=False)
    assert not (tmp_path / "index.json").exists()
    ss = open_shards(tmp_path)
    assert ss.ids == [r.id for r in records] and ss.config == CONFIG
    np.testing.assert_array_equal(ss["00004"].mmm_joints, records[4].mmm_joints)


def test_write_refusals(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:2], CONFIG)
    with pytest.raises(ValueError, match="another configuration"):
        S.write_shard(tmp_path / "shard-00001.h5", records[2:3], dict(CONFIG, preset="metric"))
    with pytest.raises(ValueError, match="already stored in another shard"):
        S.write_shard(tmp_path / "shard-00001.h5", records[1:3], CONFIG)
    with pytest.raises(ValueError, match="shard name"):
        S.write_shard(tmp_path / "motions.h5", records[2:3], CONFIG)
    with pytest.raises(ValueError, match="duplicate ids"):
        S.write_shard(tmp_path / "shard-00002.h5", [records[3], records[3]], CONFIG)
    r = records[2]
    bad = [S.ShardRecord(r.id, r.mmm_joints[:, :20], r.contacts, r.foot_heights, [], r.attrs),
           S.ShardRecord(r.id, r.mmm_joints, r.contacts * 2, r.foot_heights, [], r.attrs),
           S.ShardRecord(r.id, r.mmm_joints, r.contacts[:-1], r.foot_heights, [], r.attrs),
           S.ShardRecord(r.id, r.mmm_joints, r.contacts, r.foot_heights, [],
                         {k: v for k, v in r.attrs.items() if k != "split"}),
           S.ShardRecord(r.id, r.mmm_joints, r.contacts, r.foot_heights, [],
                         dict(r.attrs, n_frames=3)),
           S.ShardRecord("a/b", r.mmm_joints, r.contacts, r.foot_heights, [], r.attrs),
           S.ShardRecord(r.id, r.mmm_joints, r.contacts, r.foot_heights, [],
                         dict(r.attrs, extra=[1, 2]))]
    for b in bad:
        with pytest.raises(ValueError):
            S.write_shard(tmp_path / "shard-00003.h5", [b], CONFIG)
    # one file holds one dataset's records (its joints dataset is one or the other)
    t = r.n_frames
    h3d = S.ShardRecord("000007", None, r.contacts, r.foot_heights, [], dict(
        r.attrs, dataset="humanml3d", mirrored=False, source_path="x.npz", start_frame=0,
        end_frame=t, trim_frames=0, step=5, fps=20, body_model="smplh"),
        joints=np.zeros((t, 22, 3), np.float32))
    with pytest.raises(ValueError, match="one dataset, not of humanml3d and kitml"):
        S.write_shard(tmp_path / "shard-00003.h5", [records[4], h3d], CONFIG)
    # refused writes leave nothing behind, and the index is unchanged
    assert [p.name for p in tmp_path.iterdir() if "shard" in p.name] == ["shard-00000.h5"]
    assert open_shards(tmp_path).ids == ["00000", "00001"]


def test_pickle_and_many_handles(tmp_path, records, monkeypatch):
    monkeypatch.setattr(shard_reader, "MAX_OPEN_FILES", 2)
    for i, r in enumerate(records):
        S.write_shard(tmp_path / f"shard-{i:05d}.h5", [r], CONFIG)
    ss = open_shards(tmp_path)
    for r in records:  # more shards than cached handles
        np.testing.assert_array_equal(ss[r.id].foot_heights, r.foot_heights)
    assert len(ss._handles) == 2
    clone = pickle.loads(pickle.dumps(ss))
    np.testing.assert_array_equal(clone["00003"].mmm_joints, records[3].mmm_joints)
    assert clone.ids == ss.ids


def test_concurrent_writers_share_one_index(tmp_path):
    """Two processes (e.g. two --part jobs) adding shards to one folder lose no entry."""
    script = textwrap.dedent("""
        import sys, numpy as np
        from contactprep.io import shards as S
        out, tag = sys.argv[1], sys.argv[2]
        for n in range(6):
            rid = f"{tag}{n:04d}"
            rec = S.ShardRecord(rid, np.zeros((3, 21, 3), np.float32), np.zeros((3, 4), np.uint8),
                                np.zeros((3, 4), np.float32), ["t"],
                                dict(amass_path="a", amass_fps=100.0, amass_frames=3, n_frames=3,
                                     floor_height=0.0, discard=False, split="train", gtest=False,
                                     status="matched"))
            S.write_shard(f"{out}/shard-p{tag}of2-{n:05d}.h5", [rec], {"preset": "humor"})
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path), tag])
             for tag in ("1", "2")]
    assert [p.wait(timeout=60) for p in procs] == [0, 0]
    ss = open_shards(tmp_path)
    assert ss.ids == [f"{t}{n:04d}" for t in "12" for n in range(6)]


def test_file_lock(tmp_path):
    path = tmp_path / "x.lock"
    with S.FileLock(path, note="first") as lock:
        assert lock.held and S.lock_is_held(path)
        with pytest.raises(S.LockHeld, match=r"x\.lock is held by process %d" % os.getpid()):
            S.FileLock(path).acquire()
    assert not S.lock_is_held(path)
    # a lock file left by a dead process (no flock held any more) is simply taken over
    path.write_text(json.dumps({"pid": 999999, "host": "h", "started": "s", "command": "c"}))
    with S.FileLock(path):
        assert S.read_lock_holder(path)["pid"] == os.getpid()


def test_a_forked_child_does_not_keep_its_parents_lock(tmp_path):
    """``label`` forks its workers while it holds label.lock. A parent killed while its
    child lives on must not leave the lock held through the child's copy of the descriptor
    (the kernel's flock lives as long as any copy): the child closes its copies at fork."""
    path = tmp_path / "x.lock"
    script = textwrap.dedent(f"""
        import os, time
        from contactprep.io import shards as S
        lock = S.FileLock({str(path)!r}).acquire()
        child = os.fork()
        if child == 0:
            null = os.open(os.devnull, os.O_RDWR)
            os.dup2(null, 1), os.dup2(null, 2)  # the test must not wait for our pipes
            time.sleep(5)
            os._exit(0)
        print(child, flush=True)
        os._exit(0)  # dies holding the lock
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 0, out.stderr
    child = int(out.stdout)
    try:
        state = Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0]
        assert state != "Z"                      # the child is still alive ...
        assert not S.lock_is_held(path)          # ... and the lock is free
    finally:
        os.kill(child, 9)


def test_shard_names():
    assert S.parse_shard_name("shard-00012.h5") == (None, 12, False)
    assert S.parse_shard_name("shard-p2of8-00003.h5.partial") == ((2, 8), 3, True)
    for other in ("shard-12.h5", "shard-p0of2-00000.h5", "index.json", ".shard-00000.h5.x.tmp"):
        assert S.parse_shard_name(other) is None


def test_index_object_round_trip(tmp_path, records):
    a = S.write_shard_file(tmp_path / "shard-00000.h5", records[:3], CONFIG)
    b = S.write_shard_file(tmp_path / "shard-00001.h5", records[2:5], CONFIG)  # 00002 twice
    index = S.ShardIndex.from_entries(CONFIG, {"shard-00001.h5": b, "shard-00000.h5": a})
    assert index.shard_of["00002"] == "shard-00000.h5"  # the first name keeps a shared id
    index.save(tmp_path)
    loaded = S.ShardIndex.load(tmp_path)
    assert loaded == index and loaded.to_json() == json.loads((tmp_path / "index.json").read_text())
    assert loaded.entry("shard-00001.h5")["records"].keys() == {"00003", "00004"}
    assert S.ShardIndex.scan(tmp_path).to_json() == loaded.to_json()
    loaded.check_files(tmp_path)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_reconcile_trusts_scans_and_removes(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:2], CONFIG)
    S.write_shard(tmp_path / "shard-00001.h5", records[2:4], CONFIG)
    # never indexed (a writer killed between the rename and the index update)
    S.write_shard(tmp_path / "shard-00002.h5", records[4:5], CONFIG, update_index=False)
    damaged = tmp_path / "shard-00001.h5"
    raw = bytearray(damaged.read_bytes())
    raw[-100] ^= 0xFF
    damaged.write_bytes(bytes(raw))
    lines = []
    found, removed = S.reconcile(tmp_path, lines.append)
    assert sorted(found) == ["shard-00000.h5", "shard-00002.h5"] and removed == ["shard-00001.h5"]
    assert not damaged.exists() and len(lines) == 1 and "SHA-256 differs" in lines[0]
    assert all(e["config"] == CONFIG for e in found.values())
    assert found["shard-00002.h5"]["records"].keys() == {"00004"}
    # an unreadable index is rebuilt from the shards (every one read in full)
    (tmp_path / "index.json").write_text("{broken")
    found, removed = S.reconcile(tmp_path, lines.append)
    assert sorted(found) == ["shard-00000.h5", "shard-00002.h5"] and removed == []
    assert "rebuilding it from the shards" in lines[-1]


def test_a_failed_write_leaves_no_file(tmp_path, records, monkeypatch):
    S.write_shard(tmp_path / "shard-00000.h5", records[:1], CONFIG)
    before = sorted(p.name for p in tmp_path.iterdir())
    (tmp_path / "shard-00001.h5.partial").write_bytes(b"left by a killed writer")

    def boom(f, name, data):
        raise RuntimeError("disk full")
    monkeypatch.setattr(S, "_write_column", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        S.write_shard(tmp_path / "shard-00001.h5", records[1:2], CONFIG)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_float_planes_are_coded_only_below_6_4_bits():
    """A byte plane of entropy 6.0 bits is deflated (under 0.8 byte per byte), one of 7.0 bits
    is stored (a byte per byte, plus block headers): the coder's threshold, 6.4 bits, lies
    between. Either way the stream is standard zlib and decodes to the input."""
    from contactprep.io import shard_codec

    n = 1 << 14
    for modulus, coded in ((64, True), (128, False)):
        plane = (np.arange(n) % modulus).astype(np.uint8)
        assert shard_codec.plane_bits(plane) == pytest.approx(np.log2(modulus))
        out = shard_codec.deflate_planes(plane.tobytes(), 1)
        assert zlib.decompress(out) == plane.tobytes()
        assert (len(out) < 0.8 * n) if coded else (n < len(out) < n + 64)


def test_index_text_is_json_dumps_byte_for_byte(tmp_path, records):
    """index.json's writer reuses each entry's text while the entry is unchanged: the text
    is json.dumps(indent=1, sort_keys=True) exactly, before and after an entry changes."""
    from contactprep.io.shard_index import index_text

    def want(o):
        return json.dumps(o, ensure_ascii=False, sort_keys=True, indent=1) + "\n"

    S.write_shard(tmp_path / "shard-00000.h5", records, CONFIG)
    index = json.loads((tmp_path / "index.json").read_text(encoding="utf-8"))
    assert (tmp_path / "index.json").read_text(encoding="utf-8") == want(index)
    assert index_text(index) == want(index) and index_text(index) == want(index)
    rid = sorted(index["records"])[0]
    index["records"][rid]["n_frames"] += 1                    # a changed entry is rendered again
    index["shards"]["shard-00000.h5"]["size"] += 1
    index["index"]["caf\u00e9"] = "shard-00001.h5"              # a new, non-ASCII id
    assert index_text(index) == want(index)
    index["records"][rid]["n_frames"] += 1                    # the same object, changed in place
    assert index_text(index) == want(index)
    for o in ({}, {"index": {}, "records": {}, "shards": {}, "config": None},
              {"records": {"x": {"a": [1, 2.5, "\u00fc"], "b": {}}}, "shards": {"s": {}}}):
        assert index_text(o) == want(o), o
    # The reuse cache holds the last index rendered, not every entry ever seen.
    from contactprep.io import shard_index
    index_text(index)
    assert set(shard_index._RENDERED) == {(sec, k) for sec in ("index", "records", "shards")
                                          for k in index[sec]}
    index_text({"records": {"only": {"n": 1}}})
    assert set(shard_index._RENDERED) == {("records", "only")}


def test_unfinished_shard_stays_partial_until_finished(tmp_path, records, monkeypatch):
    """write_shard_file(finish=False), as label's workers call it, leaves only NAME.partial
    (a leftover to label, never a complete-looking file); finish_shard_file flushes it to
    disk before the rename and the folder after it, giving the bytes finish=True writes."""
    full = S.write_shard_file(tmp_path / "a" / "shard-00000.h5", records[:4], CONFIG)
    path = tmp_path / "b" / "shard-00000.h5"
    entry = S.write_shard_file(path, records[:4], CONFIG, finish=False)
    assert entry == full
    assert sorted(p.name for p in path.parent.iterdir()) == ["shard-00000.h5.partial"]
    with pytest.raises(InputError, match="no shard-"):
        S.ShardIndex.scan(path.parent)
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.path.exists(path)),
                                                 real_fsync(fd))[1])
    S.finish_shard_file(path)
    assert synced == [False, True]  # the file before the rename, the folder after it
    assert sorted(p.name for p in path.parent.iterdir()) == ["shard-00000.h5"]
    assert path.read_bytes() == (tmp_path / "a" / "shard-00000.h5").read_bytes()
    assert S.file_digest(path) == (entry["size"], entry["sha256"])


# ---------------------------------------------------------------- edges a wrong version passed
def _recs(n=3, t=6):
    rng = np.random.default_rng(3)
    return [make_record(i, t + i, rng) for i in range(n)]


def test_attribute_key_order_does_not_change_the_bytes(tmp_path):
    a, b = _recs(), _recs()
    for r in b:
        r.attrs = dict(reversed(list(r.attrs.items())))
    assert [list(r.attrs) for r in a] != [list(r.attrs) for r in b]
    S.write_shard_file(tmp_path / "a" / "shard-00000.h5", a, CONFIG)
    S.write_shard_file(tmp_path / "b" / "shard-00000.h5", b, CONFIG)
    assert (tmp_path / "a/shard-00000.h5").read_bytes() == (tmp_path / "b/shard-00000.h5").read_bytes()


def _damaged(tmp_path, edit):
    path = tmp_path / "shard-00000.h5"
    S.write_shard_file(path, _recs(), CONFIG)
    with h5py.File(path, "r+") as f:
        edit(f)
    return path


def _edit_attrs(key, change):
    def edit(f):
        raw = f["attrs"][1]
        attrs = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
        change(attrs)
        f["attrs"][1] = json.dumps(attrs, sort_keys=True)
    return edit


def test_scan_refuses_a_header_record_count_that_is_not_the_file_s(tmp_path):
    path = _damaged(tmp_path, lambda f: f.attrs.__setitem__("n_records", 4))
    with pytest.raises(InputError, match="holds 3 records, its header says 4"):
        scan_shard(path)


def test_scan_refuses_a_record_without_a_required_attribute(tmp_path):
    path = _damaged(tmp_path, _edit_attrs("split", lambda a: a.pop("split")))
    with pytest.raises(InputError, match=r"record '00001' lacks attributes \['split'\]"):
        scan_shard(path)


def test_scan_refuses_a_frame_count_its_arrays_do_not_have(tmp_path):
    """Record 00001 has 7 frames in the arrays; its attributes say 8."""
    path = _damaged(tmp_path, _edit_attrs("n_frames", lambda a: a.__setitem__("n_frames", 8)))
    with pytest.raises(InputError, match="00001/mmm_joints has shape"):
        scan_shard(path)


# ---------------------------------------------------------------- edges a wrong version passed (shard codec)
def test_a_long_plane_s_entropy_comes_from_every_16th_byte():
    """65536 bytes: the first 4096 zero, then byte i = (i // 16) % 256. Every 16th byte is
    then 256 zeros followed by 0..255 fifteen times over, so counts are 271 for 0 and 15 for
    each of the 255 others, out of 4096 samples. Catches sampling the first 16th of the
    plane (all zeros: 0 bits) and dividing the counts by the plane's size, not the sample's."""
    n = 1 << 16
    plane = np.zeros(n, np.uint8)
    i = np.arange(4096, n)
    plane[4096:] = (i // 16) % 256
    p0, p = 271 / 4096, 15 / 4096
    want = -(p0 * np.log2(p0) + 255 * p * np.log2(p))  # about 7.82 bits
    assert C.plane_bits(plane) == pytest.approx(want, abs=1e-9)
    assert 7.8 < want < 7.85


def test_each_plane_of_a_chunk_is_coded_by_its_own_entropy():
    """Two shuffled planes of 16384 bytes: plane 0 is i % 64 (6 bits: deflated, its period
    makes it tiny), plane 1 is i % 256 (8 bits: stored, 16384 bytes plus block headers).
    Catches deciding every plane from plane 0 (both deflated: far under 16384 bytes) and
    estimating the entropy across planes instead of along one (both stored: over 32768)."""
    n = 1 << 14
    i = np.arange(n)
    raw = np.concatenate([i % 64, i % 256]).astype(np.uint8).tobytes()
    assert C.plane_bits(np.frombuffer(raw[n:], np.uint8)) == pytest.approx(8.0)
    out = C.deflate_planes(raw, 2)
    assert zlib.decompress(out) == raw
    assert n < len(out) < n + 512


def test_float_chunks_are_the_plane_coder_s_stream_of_the_shuffled_chunk():
    """A float32 array's chunk is deflate_planes of HDF5's byte shuffle of it (byte k of
    every value, k = 0..3, one plane after the other); contacts (uint8) are plain zlib.
    Catches the float/int branches swapped (floats through whole-chunk zlib)."""
    rng = np.random.default_rng(0)
    arr = rng.normal(size=(100, 4)).astype(np.float32)
    enc = C.encode_array(arr)
    b = arr.view(np.uint8).reshape(-1, 4)           # 400 values x 4 bytes (little-endian)
    shuffled = b"".join(b[:, k].tobytes() for k in range(4))
    assert enc.chunk == (100, 4) and enc.dtype == "<f4"
    assert enc.chunks == [(0, C.deflate_planes(shuffled, 4))]
    contacts = (rng.random((100, 4)) < 0.5).astype(np.uint8)
    (start, z), = C.encode_array(contacts).chunks
    assert start == 0 and zlib.decompress(z) == contacts.tobytes()


def test_an_edge_chunk_one_frame_short_is_padded_to_a_full_chunk():
    """4095 frames of uint8 (one byte: shuffling changes nothing): chunk 2 holds frames 2048-4094 (2047 of them) and one zero frame of
    padding, so it decodes to 2048 frames like every chunk. Catches padding only chunks
    shorter than CHUNK_FRAMES - 1."""
    t = 2 * C.CHUNK_FRAMES - 1
    arr = (np.arange(t * 4) % 251 + 1).astype(np.uint8).reshape(t, 4)  # no zero byte
    enc = C.encode_array(arr)
    assert [s for s, _ in enc.chunks] == [0, 2048]
    last = np.frombuffer(zlib.decompress(enc.chunks[1][1]), np.uint8).reshape(2048, 4)
    np.testing.assert_array_equal(last[:2047], arr[2048:])
    np.testing.assert_array_equal(last[2047], [0, 0, 0, 0])


# ---------------------------------------------------------------- edges a wrong version passed (shard reader)
def _fds(path):
    """This process's file descriptors open on ``path``."""
    target = os.path.realpath(path)
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{fd}") == target:
                out.append(fd)
        except OSError:
            pass
    return out


def _set(d, entries):
    """A ShardSet over ``entries`` (name -> entry) without open_shards' size check."""
    return S.ShardSet(d, S.ShardIndex.from_entries(CONFIG, entries))


def test_a_version_2_humanml3d_group_reads_joints_contacts_and_heights(tmp_path):
    """A version-2 record group holding ``joints`` (a HumanML3D record) reads back with
    mmm_joints None and each array under its own name. Catches contacts and foot heights
    swapped in that branch."""
    t = 4
    joints = np.arange(t * 22 * 3, dtype=np.float32).reshape(t, 22, 3)
    contacts = np.array([[1, 0, 0, 1]] * t, np.uint8)
    heights = np.full((t, 4), 0.25, np.float32)
    attrs = {"amass_path": "a.npz", "amass_fps": 20.0, "amass_frames": t, "n_frames": t,
             "floor_height": 0.0, "discard": False, "split": "train", "gtest": False,
             "status": "matched", "dataset": "humanml3d", "mirrored": False,
             "source_path": "x.npz", "start_frame": 0, "end_frame": t, "trim_frames": 0,
             "step": 5, "fps": 20, "body_model": "smplh"}
    with h5py.File(tmp_path / "shard-00000.h5", "w") as f:
        f.attrs["schema"] = "contactprep-shards"
        f.attrs["schema_version"] = np.int64(2)
        f.attrs.create("config", json.dumps(CONFIG), dtype=S._STR)
        f.attrs["n_records"] = np.int64(1)
        g = f.create_group("000007")
        g["joints"], g["contacts"], g["foot_heights"] = joints, contacts, heights
        g.create_dataset("texts", data=np.array([], dtype=object), dtype=S._STR)
        for k, v in attrs.items():
            g.attrs[k] = v
    ss = S.ShardSet(tmp_path, S.ShardIndex.scan(tmp_path))
    got = ss["000007"]
    assert got.mmm_joints is None and got.dataset == "humanml3d" and got.n_frames == 4
    np.testing.assert_array_equal(got.joints, joints)
    assert got.contacts.dtype == np.uint8 and got.contacts.tolist() == [[1, 0, 0, 1]] * 4
    assert got.foot_heights.tolist() == [[0.25] * 4] * 4
    assert got.texts == [] and got.attrs == attrs


def test_an_id_the_index_lists_but_the_shard_lacks_is_an_input_error(tmp_path, records):
    """Catches the KeyError escaping, which a Mapping's caller reads as "no such id"."""
    entry = S.write_shard_file(tmp_path / "shard-00000.h5", records[:2], CONFIG)
    entry["records"]["00099"] = dict(entry["records"]["00000"])
    ss = _set(tmp_path, {"shard-00000.h5": entry})
    assert "00099" in ss
    with pytest.raises(InputError, match=r"shard-00000\.h5.*id 00099 is listed in index\.json "
                                         r"but not in the shard"):
        ss["00099"]


def test_a_record_s_unparseable_texts_are_an_input_error_naming_the_shard(tmp_path, records):
    """A record whose texts are not JSON: InputError 'cannot read id ...: shard corrupt'
    naming the file, not a raw JSONDecodeError (a ValueError); other records still read."""
    path = tmp_path / "shard-00000.h5"
    entry = S.write_shard_file(path, records[:3], CONFIG)
    with h5py.File(path, "r+") as f:
        f["texts"][1] = "[not json"
    ss = _set(tmp_path, {"shard-00000.h5": entry})
    with pytest.raises(InputError, match=r"shard-00000\.h5.*cannot read id 00001: shard corrupt"):
        ss["00001"]
    assert ss["00002"].texts == records[2].texts


def _one_per_shard(tmp_path, recs):
    entries = {f"shard-{i:05d}.h5": S.write_shard_file(tmp_path / f"shard-{i:05d}.h5", [r], CONFIG)
               for i, r in enumerate(recs)}
    return _set(tmp_path, entries)


def test_the_handle_cache_keeps_the_most_recently_read_shards(tmp_path, records, monkeypatch):
    """Two cached handles; reading shards 0, 1, 0, 2 evicts 1 (least recently read), and a
    handle it evicts is closed, even one still referenced elsewhere (dropping the cache's
    reference alone closes it only when no other is left). Catches a first-in-first-out
    cache (evicts 0) and evicted handles left open."""
    monkeypatch.setattr(shard_reader, "MAX_OPEN_FILES", 2)
    ss = _one_per_shard(tmp_path, records[:3])
    opened = []
    real = shard_reader.open_shard_file
    monkeypatch.setattr(shard_reader, "open_shard_file",
                        lambda path: opened.append(path.name) or real(path))
    ss["00000"], ss["00001"]
    kept = ss._handles["shard-00001.h5"][0]
    for rid in ("00000", "00002", "00000"):
        ss[rid]
    assert opened == ["shard-00000.h5", "shard-00001.h5", "shard-00002.h5"]
    assert list(ss._handles) == ["shard-00002.h5", "shard-00000.h5"]
    assert not kept and _fds(tmp_path / "shard-00001.h5") == []  # h5py: False once closed
    assert len(_fds(tmp_path / "shard-00000.h5")) == 1
    ss.close()


def test_close_closes_every_handle_and_a_later_read_reopens(tmp_path, records):
    """Catches close() leaving the files open (seen through a reference kept to a handle:
    without one, dropping the cache closes them anyway), and close() keeping the closed
    handles cached (the next read would fail as a 'corrupt' shard)."""
    ss = _one_per_shard(tmp_path, records[:2])
    ss["00000"], ss["00001"]
    kept = [f for f, _ in ss._handles.values()]
    assert all(_fds(tmp_path / f"shard-0000{i}.h5") for i in (0, 1))
    ss.close()
    assert not any(kept) and not any(_fds(tmp_path / f"shard-0000{i}.h5") for i in (0, 1))
    np.testing.assert_array_equal(ss["00001"].foot_heights, records[1].foot_heights)
    ss.close()


def test_a_shard_whose_record_table_is_refused_is_closed(tmp_path, records):
    """A version-3 file without foot_heights: InputError, and no descriptor left on it while
    the caller keeps the error (its traceback holds the handle, so only close() frees it)."""
    path = tmp_path / "shard-00000.h5"
    entry = S.write_shard_file(path, records[:2], CONFIG)
    with h5py.File(path, "r+") as f:
        del f["foot_heights"]
    ss = _set(tmp_path, {"shard-00000.h5": entry})
    with pytest.raises(InputError, match="corrupt shard") as err:
        ss["00000"]
    assert _fds(path) == [] and ss._handles == {} and err.value


def test_a_forked_child_opens_its_own_handles(tmp_path, records, monkeypatch):
    """HDF5 handles must not cross a fork: a child reading a shard its parent has open
    opens it again. Catches the child reusing the parent's cached handle."""
    ss = _one_per_shard(tmp_path, records[:1])
    opened = []
    real = shard_reader.open_shard_file
    monkeypatch.setattr(shard_reader, "open_shard_file",
                        lambda path: opened.append(path.name) or real(path))
    ss["00000"]
    pid = os.fork()
    if pid == 0:  # the child: exit status 0 only when it opened the file itself
        ok = False
        try:
            ok = ss["00000"].n_frames == 1 and opened == ["shard-00000.h5"] * 2
        except BaseException:
            pass
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0
    assert opened == ["shard-00000.h5"]  # the parent kept its handle
    ss.close()


def test_ids_are_sorted_across_shards_whose_ids_interleave(tmp_path, records):
    """A scanned folder (no index.json) lists ids shard by shard; ``ids`` is sorted anyway.
    Catches ids in index order."""
    S.write_shard(tmp_path / "shard-00000.h5", [records[0], records[2]], CONFIG, update_index=False)
    S.write_shard(tmp_path / "shard-00001.h5", [records[1]], CONFIG, update_index=False)
    ss = S.open_shards(tmp_path)
    assert ss.ids == ["00000", "00001", "00002"] and list(ss) == ss.ids


def test_a_file_given_as_the_shard_folder_is_not_found(tmp_path, records):
    S.write_shard(tmp_path / "shard-00000.h5", records[:1], CONFIG)
    with pytest.raises(InputError, match="shard folder not found"):
        S.open_shards(tmp_path / "shard-00000.h5")


# ---------------------------------------------------------------- edges a wrong version passed (shard schema)
H3D_ATTRS = dict(dataset="humanml3d", mirrored=False, source_path="x.npz", start_frame=0,
                 end_frame=5, trim_frames=0, step=5, fps=20, body_model="smplh")


def _rec(rid="00001", t=5, **changes):
    """A valid 5-frame KIT-ML record with some fields replaced (``attrs`` merged)."""
    r = make_record(1, t, np.random.default_rng(0))
    attrs = dict(r.attrs, **changes.pop("attrs", {}))
    fields = dict(id=rid, mmm_joints=r.mmm_joints, contacts=r.contacts,
                  foot_heights=r.foot_heights, texts=r.texts, attrs=attrs)
    fields.update(changes)
    return S.ShardRecord(**fields)


def test_shard_numbers_have_five_digits_or_more():
    """Catches a pattern accepting four digits (shard-0012.h5)."""
    assert SS.parse_shard_name("shard-0012.h5") is None
    assert SS.parse_shard_name("shard-p1of2-0012.h5") is None
    assert SS.parse_shard_name("shard-123456.h5") == (None, 123456, False)


def test_shard_files_lists_files_only_sorted_by_name(tmp_path):
    """Catches a folder named like a shard being listed, and directory order kept."""
    names = [f"shard-{n:05d}.h5" for n in (10, 2, 31, 7, 1, 25, 3, 12)] + ["shard-p1of2-00000.h5"]
    for name in names:
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "shard-00004.h5").mkdir()
    assert [p.name for p in SS.shard_files(tmp_path)] == [
        "shard-00001.h5", "shard-00002.h5", "shard-00003.h5", "shard-00007.h5", "shard-00010.h5",
        "shard-00012.h5", "shard-00025.h5", "shard-00031.h5", "shard-p1of2-00000.h5"]


NAN = float("nan")


@pytest.mark.parametrize("rec, message", [
    (lambda: _rec(rid=""), r"record id '' must be a non-empty string"),
    (lambda: _rec(rid=".."), r"record id '\.\.' must be"),
    (lambda: _rec(rid=".hidden"), r"record id '\.hidden' must be"),
    (lambda: _rec(t=0, attrs={"n_frames": 0, "amass_frames": 0}),
     r"00001: mmm_joints must be \(T, 21, 3\) with T >= 1, got \(0, 21, 3\)"),
    (lambda: _rec(foot_heights=np.zeros((5, 3), np.float32)),
     r"contacts \(5, 4\) and foot_heights \(5, 3\) must both be \(5, 4\)"),
    (lambda: _rec(contacts=np.full((5, 4), 0.5)), r"00001: contacts must be 0/1"),
    (lambda: _rec(contacts=np.full((5, 4), 256)), r"00001: contacts must be 0/1"),
    (lambda: _rec(foot_heights=np.where(np.eye(5, 4) > 0, np.nan, 0.1)),
     r"00001: mmm_joints and foot_heights must be finite"),
    (lambda: _rec(texts=["fine", b"bytes"]), r"00001: texts must be strings"),
    (lambda: _rec(attrs={"floor_height": NAN}), r"00001: attrs \['floor_height'\] are not finite"),
    (lambda: _rec(attrs={"amass_path": "KIT/\ud800.npz"}),
     r"'00001': attr 'amass_path' is not valid Unicode \(a lone surrogate at character 4\)"),
    (lambda: _rec(rid="x\udc80"), r"id is not valid Unicode \(a lone surrogate at character 1\)"),
    (lambda: _rec(attrs={"n_frames": 6}), r"00001: attrs n_frames=6 but the arrays have 5 frames"),
], ids=["empty id", "dot-dot id", "dot id", "no frames", "heights shape", "contacts 0.5",
        "contacts 256", "nan heights", "bytes text", "nan attr", "surrogate attr",
        "surrogate id", "n_frames too large"])
def test_check_record_refuses(rec, message):
    """Each catches one dropped or loosened check of check_record (the writer would store
    the record, or fail on the whole shard instead of naming the motion)."""
    with pytest.raises(ValueError, match=message):
        SS.check_record(rec())


def test_a_humanml3d_record_needs_its_own_attributes():
    """A HumanML3D record without ``fps`` is refused; with all of them it is accepted (and
    a KIT-ML record needs none of them). Catches REQUIRED_ATTRS alone being checked."""
    joints = np.zeros((5, 22, 3), np.float32)
    r = _rec(mmm_joints=None, joints=joints, attrs=H3D_ATTRS)
    assert SS.check_record(r).joints.shape == (5, 22, 3)
    del r.attrs["fps"]
    with pytest.raises(ValueError, match=r"00001: attrs lack \['fps'\]"):
        SS.check_record(r)


def test_plain_value_converts_numpy_and_bytes():
    """np.float32 -> float, bytes -> str (UTF-8), np.bool_ -> bool before int. Catches
    np.float32 refused and bytes stored as their repr "b'...'"."""
    got = SS.check_record(_rec(attrs={"a": np.float32(1.5), "b": "caf\u00e9".encode(),
                                      "c": np.bool_(False), "d": np.uint16(7)})).attrs
    assert [(got[k], type(got[k])) for k in "abcd"] == [(1.5, float), ("caf\u00e9", str),
                                                       (False, bool), (7, int)]


def test_config_json_is_sorted_and_strict():
    """Catches keys written in the given order (the same configuration, other bytes) and
    NaN written as the non-JSON token NaN."""
    assert SS.config_json({"b": 1, "a": "\u00e9"}) == '{"a": "\u00e9", "b": 1}'
    with pytest.raises(ValueError, match="config must be a JSON-serialisable dict"):
        SS.config_json({"thresh": math.nan})


def _header_file(path, schema, version):
    with h5py.File(path, "w") as f:
        if schema is not None:
            f.attrs["schema"] = schema
        f.attrs["schema_version"] = np.int64(version)
    return path


@pytest.mark.parametrize("schema, version, message", [
    ("another-format", 3, r"not a contactprep-shards file \(schema attribute 'another-format'\)"),
    (None, 3, r"not a contactprep-shards file \(schema attribute None\)"),
    ("contactprep-shards", 4, r"shard schema version 4; this contactprep reads "
                              r"versions 1, 2, 3"),
    ("contactprep-shards", 0, r"shard schema version 0;"),
])
def test_open_shard_file_refuses_other_headers_and_closes_them(tmp_path, schema, version, message):
    """Catches the schema attribute not checked, a version above 3 accepted, and the refused
    file left open (while the caller keeps the error, its traceback holds the handle)."""
    path = _header_file(tmp_path / "x.h5", schema, version)
    with pytest.raises(InputError, match=message) as err:
        SS.open_shard_file(path)
    assert _fds(path) == [] and err.value


def test_open_shard_file_accepts_a_fixed_length_bytes_schema(tmp_path):
    """Other writers (MATLAB, h5py with np.bytes_) store the schema as fixed-length bytes."""
    path = _header_file(tmp_path / "x.h5", np.bytes_(b"contactprep-shards"), 3)
    f = SS.open_shard_file(path)
    assert SS.is_columnar(f)
    f.close()


def _table_edit(tmp_path, edit):
    """A version-3 file of records of 6, 7 and 8 frames (offsets 0, 6, 13, 21), edited."""
    recs = [make_record(i, 6 + i, np.random.default_rng(i)) for i in range(3)]
    path = tmp_path / "shard-00000.h5"
    S.write_shard_file(path, recs, CONFIG)
    with h5py.File(path, "r+") as f:
        assert f["offsets"][()].tolist() == [0, 6, 13, 21]
        edit(f)
    return path


def _replace(name, data):
    def edit(f):
        del f[name]
        f.create_dataset(name, data=data)
    return edit


@pytest.mark.parametrize("edit", [
    _replace("offsets", np.array([1, 6, 13, 21], np.int64)),
    _replace("offsets", np.array([0, 6, 6, 21], np.int64)),
    _replace("offsets", np.array([0, 13, 6, 21], np.int64)),
    _replace("texts", np.array(["[]", "[]"], dtype=S._STR)),
    _replace("ids", np.array(["00000", "00000", "00002"], dtype=S._STR)),
], ids=["first offset 1", "empty record", "offsets decrease", "texts short", "duplicate id"])
def test_a_record_table_that_does_not_fit_is_refused(tmp_path, edit):
    """Catches each of Columns' checks dropped or loosened (offsets not from 0, records of
    no frames, a short texts column, an id twice)."""
    with h5py.File(_table_edit(tmp_path, edit), "r") as f:
        with pytest.raises(ValueError, match=r"its record table .* do not fit its 21 frames "
                                             r"of mmm_joints"):
            SS.Columns(f)


def test_read_attrs_gives_plain_python_values(tmp_path):
    """HDF5 attributes as h5py returns them (numpy scalars, fixed-length bytes, str) come back
    as int, float, bool and str. Catches numpy scalars and bytes kept."""
    with h5py.File(tmp_path / "a.h5", "w") as f:
        f.attrs["n"] = np.int64(7)
        f.attrs["x"] = np.float64(0.5)
        f.attrs["b"] = np.bool_(True)
        f.attrs["s"] = np.bytes_(b"matched")
        f.attrs["u"] = "caf\u00e9"
        got = SS.read_attrs(f.attrs)
    assert got == {"n": 7, "x": 0.5, "b": True, "s": "matched", "u": "caf\u00e9"}
    assert {k: type(v) for k, v in got.items()} == {"n": int, "x": float, "b": bool,
                                                   "s": str, "u": str}
    z = SS.read_attrs({"z": np.array(3)})["z"]  # a 0-d array (not what h5py gives)
    assert z == 3 and type(z) is int
