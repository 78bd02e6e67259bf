"""KIT-ML readers and writer: valid files round-trip exactly; every malformed file raises
InputError naming the file."""
import json
import os

import numpy as np
import pytest

from contactprep.io import InputError, kitml

ROW_CELLS = 64


def _joints(t=30, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(t, 21, 3)) * 700).astype(np.float32)


def _write_csv(path, rows, header=True):
    lines = [kitml.FKE_HEADER] if header else []
    lines += [",".join(str(c) for c in row) for row in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _rows(t=5, cells=ROW_CELLS):
    return [[i] + [float(i * 100 + c) for c in range(cells - 1)] for i in range(t)]


def _raises(path, func, *words):
    with pytest.raises(InputError) as info:
        func(path)
    msg = str(info.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg
    return msg


# --- valid ---------------------------------------------------------------------------------

def test_write_then_read_roundtrips_exactly(tmp_path):
    joints = _joints(37)
    texts = ["a person walks forward", "jemand läuft — vorwärts"]
    meta = {"source": {"database": {"identifier": "kit", "motion_id": 4}}}
    fke = kitml.write_motion(tmp_path, "00017", joints, texts, meta)
    assert fke == tmp_path / "00017_fke.csv"
    m = kitml.read_motion(tmp_path, "00017")
    assert m.id == "00017" and m.fps == 100.0 and m.n_frames == 37
    assert m.joints_mm.dtype == np.float32 and m.joints_mm.shape == (37, 21, 3)
    np.testing.assert_array_equal(m.joints_mm, joints)  # 9 significant digits: exact float32
    assert m.texts == texts
    assert m.meta["nb_annotations"] == 2 and m.meta["source"]["database"]["motion_id"] == 4
    assert kitml.count_fke_frames(fke) == 37
    # a header row, then frame index + 63 numbers per row
    lines = fke.read_text().splitlines()
    assert len(lines) == 38 and lines[1].split(",")[0] == "0" and len(lines[1].split(",")) == 64
    # nothing temporary left behind
    assert sorted(os.listdir(tmp_path)) == ["00017_annotations.json", "00017_fke.csv",
                                            "00017_meta.json"]


def test_headerless_and_headed_csv_read_alike(tmp_path):
    rows = _rows(4)
    a = kitml.read_fke(_write_csv(tmp_path / "a_fke.csv", rows, header=True))
    b = kitml.read_fke(_write_csv(tmp_path / "b_fke.csv", rows, header=False))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (4, 21, 3)
    # the frame index column is dropped; joint 0 of frame 2 is cells 1..3
    np.testing.assert_array_equal(a[2, 0], [200.0, 201.0, 202.0])
    np.testing.assert_array_equal(a[3, 20], [300.0 + 60, 300.0 + 61, 300.0 + 62])
    assert kitml.count_fke_frames(tmp_path / "a_fke.csv") == 4
    assert kitml.count_fke_frames(tmp_path / "b_fke.csv") == 4


def test_crlf_and_blank_lines_counted_like_read(tmp_path):
    body = "\r\n".join([kitml.FKE_HEADER] + [",".join(map(str, r)) for r in _rows(6)])
    path = tmp_path / "c_fke.csv"
    path.write_text(body + "\r\n\r\n", encoding="utf-8", newline="")
    assert kitml.read_fke(path).shape == (6, 21, 3)
    assert kitml.count_fke_frames(path) == 6


def test_every_line_break_read_splits_at_is_counted_the_same(tmp_path):
    """A lone \\r (old Mac), \\f or \\v between rows: count_fke_frames agrees with read_fke
    (before: 0 frames, or one row short, and so a false length mismatch); an empty cell
    passes the cheap count and is refused by read_fke, naming the row."""
    lines = [kitml.FKE_HEADER] + [",".join(map(str, r)) for r in _rows(6)]
    for n, sep in enumerate(("\r", "\n\x0c", "\x0b", "\r\n")):
        path = tmp_path / f"s{n}_fke.csv"
        path.write_text(sep.join(lines) + sep, encoding="utf-8", newline="")
        assert kitml.read_fke(path).shape == (6, 21, 3)
        assert kitml.count_fke_frames(path) == 6, repr(sep)
    rows = _rows(5)
    rows[2][5] = ""
    path = _write_csv(tmp_path / "e_fke.csv", rows)
    assert kitml.count_fke_frames(path) == 5
    _raises(path, kitml.read_fke, "malformed CSV", "on line 4, cell 6")  # the file's own line
    rows = _rows(5)
    rows[4] = rows[4][:40]
    _raises(_write_csv(tmp_path / "t_fke.csv", rows), kitml.read_fke, "columns changed", "on line 6")


def test_list_ids_only_fke_files(tmp_path):
    kitml.write_motion(tmp_path, "00002", _joints(3), ["b"])
    kitml.write_motion(tmp_path, "00001", _joints(3), ["a"])
    (tmp_path / "00003_meta.json").write_text('{"nb_annotations": 0}')
    (tmp_path / ".00004_fke.csv.abc.tmp").write_text("partial")
    (tmp_path / ".00005_fke.csv").write_text("hidden")
    assert kitml.list_ids(tmp_path) == ["00001", "00002"]
    _raises(tmp_path / "nope", kitml.list_ids, "not found")


def test_empty_annotations_are_valid(tmp_path):
    kitml.write_motion(tmp_path, "00009", _joints(3), [])
    assert kitml.read_motion(tmp_path, "00009").texts == []
    assert kitml.read_meta(tmp_path / "00009_meta.json") == {"nb_annotations": 0}


# --- invalid fke ---------------------------------------------------------------------------

def test_fke_missing_file(tmp_path):
    _raises(tmp_path / "x_fke.csv", kitml.read_fke, "not found")
    _raises(tmp_path / "x_fke.csv", kitml.count_fke_frames, "not found")


def test_fke_wrong_column_count(tmp_path):
    path = _write_csv(tmp_path / "w_fke.csv", _rows(5, cells=61))
    _raises(path, kitml.read_fke, "61 columns", "expected 64")
    _raises(path, kitml.count_fke_frames, "61 cells")
    path = _write_csv(tmp_path / "w2_fke.csv", _rows(5, cells=67))
    _raises(path, kitml.read_fke, "67 columns")


def test_fke_ragged_rows(tmp_path):
    rows = _rows(5)
    rows[3] = rows[3][:40]
    path = _write_csv(tmp_path / "r_fke.csv", rows)
    _raises(path, kitml.read_fke, "malformed CSV")


def test_fke_non_numeric_cell(tmp_path):
    rows = _rows(5)
    rows[2][10] = "abc"
    path = _write_csv(tmp_path / "n_fke.csv", rows)
    _raises(path, kitml.read_fke, "malformed CSV")
    rows = _rows(5)
    rows[0][5] = "oops"  # the first data row is what the cheap counter inspects
    path = _write_csv(tmp_path / "n2_fke.csv", rows)
    _raises(path, kitml.count_fke_frames, "non-numeric")


@pytest.mark.parametrize("n_rows", [0, 1])
def test_fke_fewer_than_two_frames(tmp_path, n_rows):
    path = _write_csv(tmp_path / "s_fke.csv", _rows(n_rows))
    _raises(path, kitml.read_fke, "at least 2")
    _raises(path, kitml.count_fke_frames, "at least 2")


def test_fke_empty_file(tmp_path):
    path = tmp_path / "e_fke.csv"
    path.write_text("")
    _raises(path, kitml.read_fke, "at least 2")
    _raises(path, kitml.count_fke_frames, "at least 2")


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "NaN"])
def test_fke_non_finite(tmp_path, bad):
    rows = _rows(5)
    rows[3][7] = bad
    path = _write_csv(tmp_path / "f_fke.csv", rows)
    _raises(path, kitml.read_fke, "non-finite", "on line 5")  # data row 3, after the header


def test_fke_not_utf8(tmp_path):
    path = tmp_path / "u_fke.csv"
    path.write_bytes(b"\xff\xfe\x00garbage\n" * 3)
    _raises(path, kitml.read_fke, "UTF-8")
    _raises(path, kitml.count_fke_frames, "UTF-8")


# --- invalid annotations / meta ------------------------------------------------------------

# (file, its reader, content, words the error must contain)
BAD_JSON = [("annotations", content, words) for content, words in [
    ('{"a": 1}', ["JSON list", "dict"]),
    ('"just a string"', ["JSON list", "str"]),
    ('["ok", 3]', ["item 1", "int"]),
    ('["ok", null]', ["item 1"]),
    ('["unterminated', ["invalid JSON"]),
    ("", ["invalid JSON"]),
]] + [("meta", content, words) for content, words in [
    ("{}", ["missing key 'nb_annotations'"]),
    ('{"nb_annotations": "2"}', ["nb_annotations is '2'"]),
    ('{"nb_annotations": -1}', ["nb_annotations is -1"]),
    ('{"nb_annotations": true}', ["nb_annotations is True"]),
    ('{"nb_annotations": 1.5}', ["nb_annotations is 1.5"]),
    ("[1, 2]", ["JSON object", "list"]),
    ("{nope", ["invalid JSON"]),
]]


@pytest.mark.parametrize("which,content,words", BAD_JSON)
def test_annotations_and_meta_invalid(tmp_path, which, content, words):
    path = tmp_path / f"00001_{which}.json"
    path.write_text(content, encoding="utf-8")
    _raises(path, kitml.read_annotations if which == "annotations" else kitml.read_meta, *words)


def test_annotations_not_utf8_and_missing(tmp_path):
    path = tmp_path / "00001_annotations.json"
    path.write_bytes('["caf\u00e9"]'.encode("latin-1"))
    _raises(path, kitml.read_annotations, "UTF-8")
    _raises(tmp_path / "none.json", kitml.read_annotations, "not found")


def test_annotations_utf8_read(tmp_path):
    path = tmp_path / "00001_annotations.json"
    path.write_text(json.dumps(["café", "naïve"], ensure_ascii=False), encoding="utf-8")
    assert kitml.read_annotations(path) == ["café", "naïve"]


@pytest.mark.parametrize("count, read", [(3, "read_motion"), (1, "read_texts")])  # more, fewer
def test_meta_count_must_match_annotations(tmp_path, count, read):
    kitml.write_motion(tmp_path, "00001", _joints(4), ["one", "two"], {"nb_annotations": count})
    msg = _raises(tmp_path / "00001_meta.json",
                  lambda p: getattr(kitml, read)(tmp_path, "00001"), f"nb_annotations is {count}")
    assert "2 description(s)" in msg


def test_read_motion_reports_missing_meta(tmp_path):
    kitml.write_motion(tmp_path, "00001", _joints(4), ["one"])
    (tmp_path / "00001_meta.json").unlink()
    _raises(tmp_path / "00001_meta.json", lambda p: kitml.read_motion(tmp_path, "00001"),
            "not found")


# --- writer arguments ----------------------------------------------------------------------

def test_write_motion_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match=r"\(T, 21, 3\)"):
        kitml.write_motion(tmp_path, "00001", np.zeros((5, 20, 3)), ["x"])
    with pytest.raises(ValueError, match="strings"):
        kitml.write_motion(tmp_path, "00001", np.zeros((5, 21, 3)), [1])
    assert os.listdir(tmp_path) == []


def test_write_motion_replaces_existing(tmp_path):
    kitml.write_motion(tmp_path, "00001", _joints(10, seed=1), ["old"])
    new = _joints(12, seed=2)
    kitml.write_motion(tmp_path, "00001", new, ["new", "newer"])
    m = kitml.read_motion(tmp_path, "00001")
    np.testing.assert_array_equal(m.joints_mm, new)
    assert m.texts == ["new", "newer"] and m.meta["nb_annotations"] == 2
    assert len(os.listdir(tmp_path)) == 3


# --- the fast paths equal the numpy path ------------------------------------------

def _cell_text(rng, x):
    """One number in a format real exporters write (the value is only approximately x)."""
    k = int(rng.integers(9))
    if k == 0:
        return str(int(round(x)))                               # integer
    if k == 1:
        return f"{x:.{int(rng.integers(1, 7))}f}"                # fixed decimals
    if k == 2:
        return f"{x:.{int(rng.integers(1, 17))}e}"               # exponent, lower case
    if k == 3:
        return f"{x:.{int(rng.integers(1, 9))}E}"                # exponent, upper case
    if k == 4:
        return rng.choice(["-0", "-0.0", "0.0", "-0.000e+00", "0"])  # (negative) zero
    if k == 5:
        return repr(float(x))                                   # shortest round trip
    if k == 6:
        return f"{x:.25f}"                                      # more digits than float64 has
    if k == 7:
        return f"{x * 1e-7:.20g}"                               # tiny, many digits
    return f"{x:+.3f}" if x >= 0 else f"{x:.3f}"                # explicit sign


def _random_fke(rng):
    rows = int(rng.integers(2, 40))
    values = rng.normal(0, 800, size=(rows, 63)) * 10.0 ** rng.integers(-3, 4, size=(rows, 63))
    lines = [",".join([str(i)] + [_cell_text(rng, v) for v in row]) for i, row in enumerate(values)]
    if rng.random() < 0.5:
        lines.insert(0, kitml.FKE_HEADER if rng.random() < 0.7 else
                     "," + ",".join(f"c{i}" for i in range(63)))  # pandas' unnamed index
    eol = "\r\n" if rng.random() < 0.4 else "\n"
    text = eol.join(lines) + (eol if rng.random() < 0.6 else "")
    return text.encode("utf-8"), rows


@pytest.fixture(params=["compiled", "pyarrow"])
def fast_parser(request, monkeypatch):
    """read_fke's fast path with the compiled parser (built at install) or pyarrow's only."""
    if request.param == "compiled":
        assert kitml._fke is not None, "contactprep.io._fke was not built (setup.py needs a C compiler)"
    else:
        monkeypatch.setattr(kitml, "_fke", None)
    return request.param


def test_fast_paths_are_bit_equal_to_the_numpy_path(tmp_path, monkeypatch, fast_parser):
    """read_fke's fast path (``_read_fke_fast``: the compiled parser, or pyarrow's) against
    numpy's ``loadtxt`` path on 60 random files: integers, fixed decimals, exponents (e/E),
    negative zero, 25 digits, explicit signs, tiny values; with or without a header, LF or
    CRLF, with or without a final line break. The fast path must take every one of these
    files (not fall back) and give the same float32 bits as the numpy path (negative zeros
    included)."""
    rng = np.random.default_rng(13)
    path = tmp_path / "r_fke.csv"
    for trial in range(60):
        data, rows = _random_fke(rng)
        path.write_bytes(data)
        fast = kitml._read_fke_fast(path)
        assert fast is not None, (trial, data[:300])
        with monkeypatch.context() as m:
            m.setattr(kitml, "_read_fke_fast", lambda p: None)
            slow = kitml.read_fke(path)
        assert fast.shape == slow.shape == (rows, 21, 3) and fast.dtype == slow.dtype
        np.testing.assert_array_equal(fast.view(np.uint32), slow.view(np.uint32),
                                      err_msg=f"trial {trial}")
        assert np.array_equal(kitml.read_fke(path).view(np.uint32), fast.view(np.uint32))
        assert kitml.count_fke_frames(path) == rows


def _parse(text: bytes, ncols=kitml.N_COLUMNS, rows=None):
    rows = text.count(b"\n") + 1 if rows is None else rows
    out = np.full((rows, ncols - 1), np.nan, dtype=np.float32)
    return kitml._fke.parse_into(text, out, ncols), out


def test_compiled_parser_takes_plain_rows_and_refuses_everything_else():
    """The compiled parser reads LF rows of plain decimals (every one of _cell_text's
    formats but the explicit '+') to numpy's float64-then-float32 bits, and answers -1,
    leaving the file to pyarrow and numpy, for anything else."""
    assert kitml._fke is not None, "contactprep.io._fke was not built (setup.py needs a C compiler)"
    rng = np.random.default_rng(5)
    cells = [_cell_text(rng, v) for v in rng.normal(0, 800, 63 * 40) * 10.0 ** rng.integers(-3, 4, 63 * 40)]
    cells = [c.lstrip("+") for c in cells]
    lines = [",".join([str(i)] + cells[63 * i:63 * (i + 1)]) for i in range(40)]
    text = "\n".join(lines).encode()
    n, out = _parse(text)
    want = np.array([[float(c) for c in ln.split(",")[1:]] for ln in lines]).astype(np.float32)
    assert n == 40 and np.array_equal(out.view(np.uint32), want.view(np.uint32))
    n, out = _parse(text + b"\n")          # a final line break: the same 40 rows
    assert n == 40 and np.array_equal(out[:40].view(np.uint32), want.view(np.uint32))
    good = "0," + ",".join(["1.5"] * 63)
    assert _parse(f"{good}\n{good}".encode())[0] == 2
    for odd in ["+1.5", " 1.5", "1.5 ", "1.", ".5", "nan", "inf", "1e39", "-1e39", "1e", "1.5e+",
                "0x10", "1,5", "", "1.5,"]:
        row = "0," + ",".join(["1.5"] * 62 + [odd])
        # the row last and unterminated, or first or last with its line break (the
        # parser's two loops: with and without bounds checks)
        for text in (f"{good}\n{row}", f"{row}\n{good}", f"{good}\n{row}\n"):
            assert _parse(text.encode())[0] == -1, (odd, text[-30:])
    for text in [f"{good}\r\n{good}", f"{good}\n\n{good}", f"{good}\n{good}\n\n",
                 "x," + good[2:] + "\n" + good]:
        assert _parse(text.encode())[0] == -1, text[:20]
    assert _parse(f"{good}\n{good}".encode(), rows=1)[0] == -1      # more rows than room
    assert _parse(f"{good}\n{good}".encode(), ncols=63)[0] == -1    # 64 fields, 63 asked
    # values a float64 parse sends to zero or to float32's subnormals, as numpy casts them
    tiny = "0," + ",".join(["1e-50", "-1e-50", "1.4e-45", "3e-39"] + ["0"] * 59)
    n, out = _parse(f"{tiny}\n{good}".encode())
    want = np.array([1e-50, -1e-50, 1.4e-45, 3e-39]).astype(np.float32)
    assert n == 2 and np.array_equal(out[0, :4].view(np.uint32), want.view(np.uint32))


def test_both_paths_round_through_float64_like_loadtxt(tmp_path, monkeypatch, fast_parser):
    """Cells just above a float32 rounding midpoint, closer to it than half a float64 ulp:
    parsed to float64 they land on the midpoint, which rounds to even in float32 (what the
    numpy path, loadtxt + astype, gives); parsed straight to float32 they would round up.
    Both paths must give the loadtxt bits."""
    from decimal import Decimal, getcontext

    getcontext().prec = 60
    cells = []
    for lo in np.float32([1.0, 3.0, 1000.0, -250.0, 0.1, 7e5]):
        hi = np.nextafter(lo, np.float32(np.inf) if lo > 0 else np.float32(-np.inf))
        mid = (Decimal(float(lo)) + Decimal(float(hi))) / 2
        tiny = abs(mid) * Decimal(2) ** -60
        cells.append((format(mid + (tiny if lo > 0 else -tiny), "f"), lo))
    row = [c for c, _ in cells] * (63 // len(cells)) + [cells[0][0]] * (63 % len(cells))
    path = tmp_path / "m_fke.csv"
    path.write_text(kitml.FKE_HEADER + "\n" + "\n".join(f"{i}," + ",".join(row) for i in range(2))
                    + "\n", encoding="utf-8")
    fast = kitml._read_fke_fast(path)
    assert fast is not None
    monkeypatch.setattr(kitml, "_read_fke_fast", lambda p: None)
    slow = kitml.read_fke(path)
    want = np.array([float(c) for c in row], dtype=np.float64).astype(np.float32)
    np.testing.assert_array_equal(slow.reshape(2, 63)[0].view(np.uint32), want.view(np.uint32))
    np.testing.assert_array_equal(fast.view(np.uint32), slow.view(np.uint32))
    # the cells really are double-rounding cases: the correctly rounded float32 of each
    # decimal is the neighbour away from lo (it lies beyond the midpoint), and for the lo
    # with an even mantissa (1, 3, 1000, ...) float64-then-float32 gives lo instead
    his = [np.nextafter(lo, np.float32(np.inf) if lo > 0 else np.float32(-np.inf))
           for _, lo in cells]
    twice = np.array([float(c) for c, _ in cells]).astype(np.float32)
    assert (twice != np.array(his, np.float32)).sum() >= 3


# ---------------------------------------------------------------- edges a wrong version passed
def test_count_refuses_a_short_row_after_the_first(tmp_path):
    rows = _rows(6)
    rows[3] = rows[3][:-1]  # 63 cells, numbers only
    path = _write_csv(tmp_path / "00001_fke.csv", rows)
    _raises(path, kitml.count_fke_frames)


def test_count_refuses_a_lone_carriage_return_inside_a_cell(tmp_path):
    """read_fke breaks lines at a lone \\r (str.splitlines): that row becomes two short rows,
    a malformed file, and the counter must not count it as one good row."""
    path = _write_csv(tmp_path / "00001_fke.csv", _rows(5))
    text = path.read_bytes().split(b"\n")
    text[2] = text[2].replace(b".0,", b".\r0,", 1)  # inside a number: no comma lost
    path.write_bytes(b"\n".join(text))
    _raises(path, kitml.read_fke)
    _raises(path, kitml.count_fke_frames)


def test_a_value_beyond_float32_is_refused_not_read_as_inf(tmp_path):
    rows = _rows(4)
    rows[2][7] = 1e39  # finite in float64, inf in float32
    path = _write_csv(tmp_path / "00001_fke.csv", rows)
    _raises(path, kitml.read_fke, "too large for float32")
