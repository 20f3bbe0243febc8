"""Issue 19: nothing lost, nothing let in — the hostile-input and interrupted-write cases.

Every case the issue reports (except the studio's and the scale ones, tested elsewhere) is kept
here: limits on hostile files (a .npy header bomb, an .npz zip bomb, 1e400, deep JSON, K = 10⁵
components), model fields validated for every model class, atomic writes (a full disk, kill -9
while fit / simulate / bench write), bench's manifest, --force and --resume, and a simulate
whose figure fails leaving nothing.
"""

import copy
import io
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from test_cli import run  # the command-line runner of the CLI tests (tests/ on sys.path)

import stableds
from stableds import io as sio
from stableds.data import load_demos, read_raw
from stableds.demos import Demonstrations
from stableds.ds import GMRDS
from stableds.exceptions import LimitError, ModelFileError, WriteError
from stableds.io import TEMP_MARK, Limits, load, model_from_json, model_to_json, save

SRC = Path(stableds.__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("stableds: error: "), err
    assert "Traceback" not in err
    return lines[0]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if TEMP_MARK in p.name)


@pytest.fixture(scope="module")
def gmr():
    t = np.linspace(0, 1, 120)
    demos = Demonstrations.from_arrays(
        [np.c_[np.cos(3 * t) * (1 - t), np.sin(3 * t) * (1 - t)]], dt=0.01, attractor=[0, 0])
    return GMRDS(n_components=3, random_state=4).fit(demos)


@pytest.fixture(scope="module")
def gmr_file(gmr, tmp_path_factory):
    return save(gmr, tmp_path_factory.mktemp("rel") / "gmr.json")


# -- hostile data files ---------------------------------------------------------------------------
def npy_header_bomb() -> bytes:
    """A valid .npy header that claims 10¹¹ rows, followed by a few bytes of data."""
    buffer = io.BytesIO()
    np.save(buffer, np.zeros((3, 2)))
    return buffer.getvalue().replace(b"(3, 2)", b"(100000000000, 2)")


def test_npy_header_bomb_is_refused_before_allocating(tmp_path, capsys):
    path = tmp_path / "bomb.npy"
    path.write_bytes(npy_header_bomb())
    with pytest.raises(LimitError, match=r"shape \(100000000000, 2\).*above the limit of "
                                         r"100,000,000 \(Limits.max_elements\)"):
        load_demos(path)
    code, _, err = run(capsys, "fit", str(path), "--method", "gmr", "-o", str(tmp_path / "m.json"))
    assert code == 2 and "STABLEDS_MAX_ELEMENTS" in one_error_line(err)
    assert not (tmp_path / "m.json").exists()


def zip_bomb(path: Path, inflated: int) -> None:
    """An .npz whose one member inflates to ``inflated`` bytes of zeros but is small on disk:
    a 1 MiB deflate chunk (full flush, so it can be repeated) written ``inflated / 1 MiB``
    times, with the zip directory telling the truth (sizes and CRC)."""
    block = 1 << 20
    n_blocks = inflated // block
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": ((n_blocks * block) // 16, 2)})
    head = header.getvalue()
    first = bytearray(block)
    first[:len(head)] = head
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    chunk_first = comp.compress(bytes(first)) + comp.flush(zlib.Z_FULL_FLUSH)
    chunk_zero = comp.compress(bytes(block)) + comp.flush(zlib.Z_FULL_FLUSH)
    tail = comp.flush()
    crc = zlib.crc32(bytes(first))
    zeros = bytes(block)
    for _ in range(n_blocks - 1):
        crc = zlib.crc32(zeros, crc)
    body = chunk_first + chunk_zero * (n_blocks - 1) + tail
    info = zipfile.ZipInfo("positions.npy")
    info.compress_type = zipfile.ZIP_DEFLATED
    info.file_size, info.compress_size, info.CRC = n_blocks * block, len(body), crc
    with zipfile.ZipFile(path, "w") as archive:
        archive.fp.write(info.FileHeader(zip64=True))  # the raw member, then its directory
        archive.fp.write(body)
        archive.start_dir = archive.fp.tell()
        info.header_offset = 0
        archive.filelist.append(info)
        archive.NameToInfo[info.filename] = info


def test_npz_zip_bomb_is_refused_from_the_directory(tmp_path, monkeypatch, capsys):
    path = tmp_path / "bomb.npz"
    zip_bomb(path, int(2.4e9))
    assert path.stat().st_size < 5_000_000  # 2.4 GB inflated, a few MB on disk
    with zipfile.ZipFile(path) as archive:
        assert archive.infolist()[0].file_size > 2.3e9

    def no_inflating(*_a, **_k):
        raise AssertionError("a member was inflated before the directory was checked")

    monkeypatch.setattr(zipfile.ZipExtFile, "read", no_inflating)
    with pytest.raises(LimitError, match=r"inflated size .* is 2\.2 GiB, above the limit of "
                                         r"1\.0 GiB \(Limits.max_inflated_bytes\)"):
        load_demos(path)
    code, _, err = run(capsys, "fit", str(path), "--method", "gmr", "-o", str(tmp_path / "m.json"))
    assert code == 2 and "STABLEDS_MAX_INFLATED_BYTES" in one_error_line(err)


def test_npz_member_headers_are_checked_and_limits_are_overridable(tmp_path, monkeypatch,
                                                                   capsys):
    small = tmp_path / "small.npz"
    zip_bomb(small, 8 << 20)  # 8 MiB inflated, 0.5 M rows claimed
    with pytest.raises(LimitError, match="member 'positions.npy'.*Limits.max_elements"):
        read_raw(small, limits=Limits(max_elements=1000))
    with pytest.raises(LimitError, match="max_inflated_bytes"):
        read_raw(small, limits=Limits(max_inflated_bytes=1 << 20))
    good = tmp_path / "good.npz"
    np.savez(good, positions=np.random.default_rng(0).random((3, 30, 2)))
    assert load_demos(good).n_demos == 3
    with pytest.raises(LimitError, match="file size is .* above the limit of 100 bytes"):
        load_demos(good, limits=Limits(max_file_bytes=100))
    # the CLI: STABLEDS_MAX_* environment variables
    monkeypatch.setenv("STABLEDS_MAX_FILE_BYTES", "100")
    code, _, err = run(capsys, "fit", str(good), "--method", "gmr", "-o", str(tmp_path / "m"))
    assert code == 2 and "above the limit of 100 bytes" in one_error_line(err)
    monkeypatch.setenv("STABLEDS_MAX_FILE_BYTES", "lots")
    code, _, err = run(capsys, "fit", str(good), "--method", "gmr", "-o", str(tmp_path / "m"))
    assert code == 2 and "STABLEDS_MAX_FILE_BYTES must be a positive integer" in err


def test_limits_are_validated_and_scoped():
    with pytest.raises(ValueError, match="max_elements must be a positive integer"):
        Limits(max_elements=0)
    assert Limits.from_env({"STABLEDS_MAX_DIMS": "1e3", "STABLEDS_MAX_ELEMENTS": "5_000"}) == \
        Limits(max_dims=1000, max_elements=5000)
    with sio.use_limits(Limits(max_file_bytes=10)):
        assert sio.current_limits().max_file_bytes == 10
        with pytest.raises(LimitError):
            load_demos(b"demo,x,y\n0,1,2\n", format="csv")
    assert sio.current_limits() == sio.DEFAULT_LIMITS


def test_csv_cells_are_capped_before_parsing():
    text = "demo,x,y\n" + "".join(f"0,{i},{i}\n" for i in range(50))
    with pytest.raises(LimitError, match="CSV cells"):
        load_demos(text.encode(), format="csv", limits=Limits(max_elements=100))


# -- hostile model files --------------------------------------------------------------------------
@pytest.mark.parametrize("literal", ["1" + "0" * 400, "1e400", "-1e400", "NaN", "Infinity",
                                     "123456789012345678901234"])
def test_numbers_out_of_range_are_refused(gmr, literal, tmp_path, capsys):
    doc = json.loads(model_to_json(gmr))
    doc["state"]["weights_"]["data"][0] = "@@"
    text = json.dumps(doc).replace('"@@"', literal)
    with pytest.raises(LimitError, match="outside the range stableds reads from JSON"):
        model_from_json(text)
    path = tmp_path / "m.json"
    path.write_text(text)
    code, _, err = run(capsys, "evaluate", str(path), "builtin:sshape2d")
    assert code == 2 and "outside the range" in one_error_line(err)


@pytest.mark.parametrize("depth", [65, 900, 100_000])
def test_deep_json_is_refused_without_recursion(gmr, depth, tmp_path, capsys):
    doc = json.loads(model_to_json(gmr))
    text = json.dumps(doc).replace('"params": {', '"params": {"x": ' + "[" * depth
                                   + "]" * depth + ", ", 1)
    with pytest.raises(LimitError, match=f"nesting depth is {depth + 2:,}"):
        model_from_json(text)
    path = tmp_path / "deep.json"
    path.write_text(text)
    code, _, err = run(capsys, "simulate", str(path), "--start", "1,1", "-o",
                       str(tmp_path / "r.csv"))
    assert code == 2 and "Limits.max_json_depth" in one_error_line(err)
    assert sio.json_depth(b'{"a": "[[[[{{", "b": [[1], {"c": "]]"}]}') == 3


def huge_mixture_doc(K: int, d: int = 2) -> str:
    """A GMR model file with K components (valid but for its size)."""
    eye = np.tile(np.eye(d), (K, 1, 1))

    def arr(a):
        a = np.asarray(a, dtype=float)
        return {"__ndarray__": True, "dtype": "float64", "shape": list(a.shape),
                "data": a.ravel().tolist()}

    state = {"weights_": arr(np.full(K, 1 / K)), "means_": arr(np.zeros((K, d))),
             "covariances_": arr(eye), "A_": arr(-eye), "b_": arr(np.zeros((K, d))),
             "attractor_": arr(np.zeros(d))}
    return json.dumps({"format": "stableds-model", "schema_version": 2, "class": "GMRDS",
                       "params": {"n_components": K}, "state": state})


def test_component_and_dimension_caps(tmp_path, capsys):
    text = huge_mixture_doc(100_000, d=1)
    with pytest.raises(LimitError, match=r"GMRDS field 'weights_'\).*number of components is "
                                         r"100,000, above the limit of 10,000"):
        model_from_json(text)
    path = tmp_path / "huge.json"
    path.write_text(text)
    started = time.perf_counter()
    code, _, err = run(capsys, "evaluate", str(path), "builtin:sshape2d")
    assert code == 2 and "STABLEDS_MAX_COMPONENTS" in one_error_line(err)
    assert time.perf_counter() - started < 60  # refused from the file, never evaluated
    assert model_from_json(huge_mixture_doc(50), limits=Limits(max_components=50)) \
        .n_components_ == 50
    with pytest.raises(LimitError, match="state dimension is 5, above the limit of 4"):
        model_from_json(huge_mixture_doc(2, d=5), limits=Limits(max_dims=4))
    with pytest.raises(LimitError, match="number of array elements is 8"):
        model_from_json(huge_mixture_doc(2), limits=Limits(max_elements=7))


# -- every model field validated, for every model class -------------------------------------------
def _model_docs(gmr):
    """One model file document per registered class."""
    docs = {"GMRDS": json.loads(model_to_json(gmr))}
    for name in ("seds", "lpvds", "pose"):
        model = load(DATA / f"{name}_v1.json")
        docs[type(model).__name__] = json.loads(model_to_json(model))
        if name == "pose":
            docs["QuaternionDS"] = json.loads(model_to_json(model.orientation_))
    return docs


def _mixture(doc):
    """The state holding the mixture (the model's own, or its nested part's)."""
    state = doc["state"]
    while "covariances_" not in state:
        state = next(v["state"] for k, v in state.items() if k.endswith("_state_"))
    return state


def _asymmetric(s):
    cov = s["covariances_"]["data"]
    cov[1] += 0.3 * abs(cov[0]) + 0.1


def _negative_prior(s):
    w = s["weights_"]["data"]
    if len(w) == 1:
        w[0] = -1.0
        return
    w[1] += 2 * w[0]
    w[0] = -w[0]  # still sums to 1


def _unnormalized(s):
    s["weights_"]["data"] = [3 * v for v in s["weights_"]["data"]]


def _indefinite(s):
    d = s["covariances_"]["shape"][-1]
    s["covariances_"]["data"][0] = -1.0 * abs(s["covariances_"]["data"][d + 1]) - 1


def _nan(s):
    s["means_"]["data"][0] = None


def _shape(s):
    s["b_"]["shape"] = s["b_"]["shape"][::-1] if s["b_"]["shape"][0] != s["b_"]["shape"][1] \
        else [1, len(s["b_"]["data"])]


@pytest.mark.parametrize("cls", ["GMRDS", "SEDS", "LPVDS", "PoseDS", "QuaternionDS"])
@pytest.mark.parametrize("mutate, message", [
    (_asymmetric, "'covariances_' must hold symmetric matrices"),
    (_negative_prior, "'weights_' must be K ≥ 1 non-negative weights summing to 1"),
    (_unnormalized, "'weights_' must be K ≥ 1 non-negative weights summing to 1"),
    (_indefinite, "'covariances_' holds a matrix that is not positive definite"),
    (_nan, "'means_' contains NaN"),
    (_shape, "'b_' must have shape"),
])
def test_every_model_class_validates_every_field(gmr, cls, mutate, message):
    doc = copy.deepcopy(_model_docs(gmr)[cls])
    model_from_json(json.dumps(doc))  # the untouched file loads
    mutate(_mixture(doc))
    doc.pop("certificate", None)  # no summary to disagree with: the fields alone must fail
    with pytest.raises(ModelFileError, match=message):
        model_from_json(json.dumps(doc))


def test_class_specific_fields_are_validated(gmr):
    docs = _model_docs(gmr)
    cases = [
        ("SEDS", lambda s: s["joint_covariances_"]["data"].__setitem__(1, 99.0),
         "SEDS field 'joint_covariances_' must hold symmetric"),
        ("SEDS", lambda s: s.update(n_iter_=-3), "'n_iter_' must be a non-negative integer"),
        ("LPVDS", lambda s: s["P_"]["data"].__setitem__(1, 9.0),
         "LPVDS field 'P_' must hold symmetric"),
        ("LPVDS", lambda s: s.update(margin_=-1.0), "'margin_' must be ≥ 0"),
        ("PoseDS", lambda s: s["attractor_"]["data"].__setitem__(3, 3.0),
         "'attractor_' must end with a unit quaternion"),
        ("PoseDS", lambda s: s.update(position_state_=[1, 2]),
         "'position_state_' must be a model description"),
        ("PoseDS", lambda s: s.update(position_state_=s["orientation_state_"]),
         "'position_state_' holds a QuaternionDS; it must be a point model"),
        ("PoseDS", lambda s: s["position_state_"]["state"]["attractor_"]["data"]
         .__setitem__(0, 7.0), "its attractor .* must be"),
        ("QuaternionDS", lambda s: s["learner_state_"]["state"]["attractor_"]["data"]
         .__setitem__(0, 0.5), "'learner_state_': its attractor"),
    ]
    for cls, mutate, message in cases:
        doc = copy.deepcopy(docs[cls])
        mutate(doc["state"])
        doc.pop("certificate", None)
        with pytest.raises(ModelFileError, match=message):
            model_from_json(json.dumps(doc))


# -- atomic writes: a failed write ----------------------------------------------------------------
def test_atomic_write_replaces_whole_files_and_keeps_the_mode(tmp_path):
    target = tmp_path / "f.txt"
    sio.write_text(target, "old")
    sio.write_text(target, "new content", overwrite=True)
    assert target.read_text() == "new content" and leftovers(tmp_path) == []
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


@pytest.mark.parametrize("where", ["write", "fsync"])
def test_full_disk_is_a_write_error_that_keeps_the_old_file(where, gmr, gmr_file, tmp_path,
                                                            monkeypatch, capsys):
    import errno

    old = tmp_path / "m.json"
    old.write_bytes(gmr_file.read_bytes())

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    if where == "fsync":
        monkeypatch.setattr(sio.os, "fsync", full)
    else:
        real_fdopen = os.fdopen

        class FullFile:
            def __init__(self, fh):
                self.fh = fh

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.fh.close()

            def write(self, data):
                self.fh.write(data[:10])
                full()

        monkeypatch.setattr(sio.os, "fdopen", lambda fd, mode: FullFile(real_fdopen(fd, mode)))
    with pytest.raises(WriteError, match=r"cannot write .*m\.json: No space left on device "
                                         r"\(ENOSPC\); free some space"):
        save(gmr, old, overwrite=True)
    assert old.read_bytes() == gmr_file.read_bytes() and leftovers(tmp_path) == []
    code, _, err = run(capsys, "fit", "builtin:sshape2d", "--method", "gmr", "-k", "2", "-o",
                       str(old), "--force")
    assert code == 2 and "No space left on device (ENOSPC)" in one_error_line(err)
    assert old.read_bytes() == gmr_file.read_bytes() and leftovers(tmp_path) == []


def _tmpfs_available() -> bool:
    try:
        return subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k none "
                               "/mnt 2>/dev/null || mount -t tmpfs -o size=64k none /tmp"],
                              capture_output=True, timeout=20).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


@pytest.mark.skipif(not _tmpfs_available(), reason="no user namespace to mount a small tmpfs")
def test_fit_on_a_real_full_tmpfs_exits_2_and_keeps_the_old_file(gmr_file, tmp_path):
    """A 64 KiB tmpfs (mounted in a private user+mount namespace), filled up but for ~2 KiB."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = (f"mount -t tmpfs -o size=64k none {mnt} && cp {gmr_file} {mnt}/m.json && "
              f"(dd if=/dev/zero of={mnt}/fill bs=1k count=200 2>/dev/null; true) && "
              f"{sys.executable} -m stableds fit builtin:sshape2d --method gmr -k 6 "
              f"-o {mnt}/m.json --force; echo rc=$?; cmp {gmr_file} {mnt}/m.json && echo same;"
              f" ls -a {mnt}")
    env = {**os.environ, "PYTHONPATH": str(SRC), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True,
                          env=env, timeout=300)
    assert "rc=2" in proc.stdout, proc.stdout + proc.stderr
    assert "same" in proc.stdout  # the old model file is untouched
    assert TEMP_MARK not in proc.stdout  # no temporary file left
    assert "No space left on device (ENOSPC)" in one_error_line(proc.stderr)


def _disk_full_for(monkeypatch, failing) -> None:
    """Staging a file for which ``failing(path)`` is true raises ENOSPC (a full disk)."""
    real_stage = sio._stage_file

    def stage(path, data):
        if failing(path):
            raise OSError(28, "No space left on device")
        return real_stage(path, data)

    monkeypatch.setattr(sio, "_stage_file", stage)


def test_simulate_whose_figure_fails_writes_nothing(gmr_file, tmp_path, monkeypatch, capsys):
    import stableds.plotting as plotting

    def broken(*_a, **_k):
        raise ValueError("the figure cannot be drawn")

    monkeypatch.setattr(plotting, "plot_rollout", broken)
    csv, fig = tmp_path / "run.csv", tmp_path / "run.png"
    code, _, err = run(capsys, "simulate", str(gmr_file), "--start", "1,1", "-o", str(csv),
                       "--figure", str(fig))
    assert code == 2 and "the figure cannot be drawn" in one_error_line(err)
    assert sorted(os.listdir(tmp_path)) == []
    monkeypatch.undo()
    # a figure whose write fails (after the CSV was staged): neither file appears
    _disk_full_for(monkeypatch, lambda path: path.suffix == ".png")
    code, _, err = run(capsys, "simulate", str(gmr_file), "--start", "1,1", "-o", str(csv),
                       "--figure", str(fig))
    assert code == 2 and "cannot write" in one_error_line(err) and "run.png" in err
    assert sorted(os.listdir(tmp_path)) == []


# -- bench: manifest, --force, --resume -------------------------------------------------------
def _manifest_ok(folder: Path) -> dict:
    doc = json.loads((folder / "manifest.json").read_text())
    for entry in doc["files"]:
        assert sio.sha256_file(folder / entry["name"]) == entry["sha256"], entry["name"]
    present = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert present == {f["name"] for f in doc["files"]} | {"manifest.json"}
    return doc


def test_bench_force_replaces_the_folder_and_resume_keeps_finished_cells(gmr, tmp_path, capsys,
                                                                         monkeypatch):
    """The folder mechanics, with a fast stand-in for the pairs (the kill -9 test below runs
    real ones): --force with fewer methods leaves no file of the earlier methods; --resume
    runs only the pairs whose cells are missing or damaged."""
    import stableds.app.bench as bench

    calls = []

    def fake_pair(method, dataset, protocol):
        calls.append((method, dataset))
        return bench.BenchRecord(method=method, dataset=dataset, protocol=protocol, ok=True,
                                 metrics={"rmse": float(len(calls))}, n_components=3,
                                 certificate_holds=False, model=gmr.to_dict())

    monkeypatch.setattr(bench, "run_pair", fake_pair)
    out = tmp_path / "b"
    out.mkdir()
    (out / "notes.txt").write_text("not a benchmark file")
    datasets = ["--datasets", "builtin:spiral2d,builtin:sshape2d", "-o", str(out)]
    code, _, err = run(capsys, "bench", "--methods", "gmr,seds", *datasets)
    assert code == 2 and "already exists" in one_error_line(err)
    code, _, err = run(capsys, "bench", "--methods", "gmr,seds", *datasets, "--resume")
    assert code == 2 and "no manifest.json" in one_error_line(err)
    code, _, err = run(capsys, "bench", "--methods", "gmr,seds", *datasets, "--force")
    assert code == 0, err
    assert (out / "fields_seds.png").is_file() and not (out / "notes.txt").exists()
    assert len(calls) == 4
    # --force with fewer methods: the whole folder is replaced, no seds file stays
    argv = ["bench", "--methods", "gmr", *datasets]
    code, _, err = run(capsys, *argv, "--force")
    assert code == 0, err
    doc = _manifest_ok(out)
    assert not (out / "fields_seds.png").exists()
    assert not any("seds" in p.name for p in out.rglob("*"))
    assert [(c["method"], c["dataset"], c["ok"]) for c in doc["cells"]] == [
        ("gmr", "builtin:spiral2d", True), ("gmr", "builtin:sshape2d", True)]
    assert leftovers(tmp_path) == []
    first = json.loads((out / "results.json").read_text())["records"]
    # --resume: both cells are kept (no pair runs), the results are the same
    calls.clear()
    code, _, err = run(capsys, *argv, "--resume")
    assert code == 0 and calls == [], err
    _manifest_ok(out)
    assert json.loads((out / "results.json").read_text())["records"] == first
    # a damaged cell is computed again, the other kept
    (out / doc["cells"][0]["file"]).write_text("{truncated")
    code, _, err = run(capsys, *argv, "--resume")
    assert code == 0 and calls == [("gmr", "builtin:spiral2d")], err
    _manifest_ok(out)
    # --resume refuses to remove a file the manifest does not list
    (out / "mine.txt").write_text("keep me")
    code, _, err = run(capsys, *argv, "--resume")
    assert code == 2 and "mine.txt" in one_error_line(err)


# -- kill -9 while writing ------------------------------------------------------------------------
def _env():
    return {**os.environ, "PYTHONPATH": str(SRC), "OMP_NUM_THREADS": "1",
            "STABLEDS_PROGRESS": "1"}


def _check_model(path: Path, old: bytes) -> str:
    """Every file present loads; "old" when it is the old one byte for byte (a seeded refit
    may write the very same bytes)."""
    load(path)
    return "old" if path.read_bytes() == old else "new"


def _check_rollout(csv: Path, fig: Path, old: tuple[bytes, bytes]) -> str:
    import matplotlib.image

    assert load_demos(csv).n_demos == 2
    matplotlib.image.imread(fig)
    return "/".join("old" if f.read_bytes() == o else "new"
                    for f, o in zip((csv, fig), old, strict=True))


def _check_bench(folder: Path, old: bytes) -> str:
    _manifest_ok(folder)
    json.loads((folder / "results.json").read_text())
    return "old" if (folder / "manifest.json").read_bytes() == old else "new"


#: Killed by a hook at the n-th fsync of the process (after a temporary file is written and
#: before it is renamed), so the worst moment is hit every time, not only by chance.
KILL_AT_FSYNC = """
import os, signal, sys
n, real = int(sys.argv[1]), os.fsync
count = [0]
def fsync(fd):
    count[0] += 1
    if count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)
    real(fd)
os.fsync = fsync
from stableds.app.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _commands(tmp_path: Path, gmr_file: Path):
    model = tmp_path / "m.json"
    csv, fig = tmp_path / "run.csv", tmp_path / "run.png"
    bench_dir = tmp_path / "bench"
    return {
        "fit": (["fit", "builtin:sshape2d", "--method", "gmr", "-k", "3", "-o", str(model)],
                lambda: _check_model(model, state["fit"])),
        "simulate": (["simulate", str(gmr_file), "--start", "1,1", "--start", "-1,0.5",
                      "-o", str(csv), "--figure", str(fig)],
                     lambda: _check_rollout(csv, fig, state["simulate"])),
        "bench": (["bench", "--methods", "gmr", "--datasets",
                   "builtin:spiral2d,builtin:sshape2d", "-o", str(bench_dir)],
                  lambda: _check_bench(bench_dir, state["bench"])),
    }, {"fit": lambda: model.read_bytes(),
        "simulate": lambda: (csv.read_bytes(), fig.read_bytes()),
        "bench": lambda: (bench_dir / "manifest.json").read_bytes()}


state: dict = {}
#: The fsyncs to be killed at: fit (the model's temporary file, the folder), simulate (CSV,
#: figure, folder), bench (the first cell's file and folder, a later cell, the results).
KILL_POINTS = {"fit": (1, 2), "simulate": (1, 2, 3), "bench": (1, 3, 6)}


@pytest.mark.slow
@pytest.mark.parametrize("command", ["fit", "simulate", "bench"])
def test_kill_9_while_writing_leaves_old_or_complete_files(command, gmr_file, tmp_path):
    """Issue 19: kill -9 during fit / simulate / bench. A first run writes the old outputs;
    then runs with --force are killed (a) at each fsync in turn (the moment a temporary file is
    complete but not yet renamed) and (b) at seeded random moments. Every file present must
    load, or be the old one; a resumed bench completes."""
    commands, snapshot = _commands(tmp_path, gmr_file)
    argv, check = commands[command]
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "stableds", *argv], env=_env(), check=True,
                   capture_output=True, timeout=600)
    duration = time.perf_counter() - started
    state[command] = snapshot[command]()
    seen = set()
    for n in KILL_POINTS[command]:  # killed at the n-th fsync
        proc = subprocess.run([sys.executable, "-c", KILL_AT_FSYNC, str(n), *argv, "--force"],
                              env=_env(), capture_output=True, timeout=600)
        assert proc.returncode in (0, -signal.SIGKILL), proc.stderr.decode()[-2000:]
        seen.add((proc.returncode, check()))
    assert (-signal.SIGKILL, "old") in seen or (-signal.SIGKILL, "old/old") in seen, seen
    rng = np.random.default_rng(19)
    for delay in rng.uniform(0.3, 1.0, size=3) * duration:
        proc = subprocess.Popen([sys.executable, "-m", "stableds", *argv, "--force"],
                                env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        seen.add((proc.returncode, check()))
    # a later run completes; what killed runs left are hidden temporary files only
    extra = ["--resume"] if command == "bench" else ["--force"]
    subprocess.run([sys.executable, "-m", "stableds", *argv, *extra], env=_env(), check=True,
                   capture_output=True, timeout=600)
    check()
    for name in leftovers(tmp_path):
        assert name.startswith(".") and name.endswith(TEMP_MARK)


def test_mat_variables_are_capped_before_loadmat(tmp_path, monkeypatch):
    import scipy.io

    import stableds.data.loaders as loaders

    packed, plain = tmp_path / "packed.mat", tmp_path / "plain.mat"
    scipy.io.savemat(packed, {"data": np.zeros((1000, 1000))}, do_compression=True)
    scipy.io.savemat(plain, {"data": np.zeros((400, 400))})
    assert packed.stat().st_size < 20_000  # 8 MB of zeros inflated

    def no_loadmat(*_a, **_k):
        raise AssertionError("loadmat ran before the inflated size was checked")

    monkeypatch.setattr(loaders, "loadmat", no_loadmat)
    for path in (packed, plain):
        with pytest.raises(LimitError, match="inflated size of the variables .* above the limit "
                                             r"of 1\.0 MiB"):
            read_raw(path, limits=Limits(max_inflated_bytes=1 << 20))
    monkeypatch.undo()
    assert read_raw(packed).fields["data"].shape == (1000, 1000)


def test_lpvds_yaml_imports_are_validated_like_model_files(tmp_path):
    import yaml

    from stableds.formats import export_lpvds_yaml, load_lpvds_yaml

    path = export_lpvds_yaml(load(DATA / "lpvds_v1.json"), tmp_path / "m.yml")
    doc = yaml.safe_load(path.read_text())
    assert load_lpvds_yaml(path).n_components_ == doc["K"]
    M = doc["M"]
    cases = [("Sigma", 1, 5.0, "'covariances_' must hold symmetric matrices"),
             ("Priors", 0, -0.5, "Priors must be non-negative with a positive sum")]
    for key, index, value, message in cases:
        bad = copy.deepcopy(doc)
        bad[key][index] = value + (bad[key][index] if key == "Sigma" else 0.0)
        path.write_text(yaml.safe_dump(bad))
        with pytest.raises(ModelFileError, match=message):
            load_lpvds_yaml(path)
    bad = copy.deepcopy(doc)
    bad["K"] = 20_000
    path.write_text(yaml.safe_dump(bad))
    with pytest.raises(LimitError, match="K \\(components\\) is 20,000, above the limit"):
        load_lpvds_yaml(path)
    assert M == 2


def test_bench_that_fails_before_any_pair_leaves_no_staging_folder(tmp_path, capsys,
                                                                   monkeypatch):
    import stableds.app.bench as bench

    def unreachable(*_a, **_k):
        raise ValueError("cannot reach the Dask scheduler")

    monkeypatch.setattr(bench, "_run_dask", unreachable)
    code, _, err = run(capsys, "bench", "--methods", "gmr", "--datasets", "builtin:spiral2d",
                       "--scheduler", "tcp://127.0.0.1:9", "-o", str(tmp_path / "b"))
    assert code == 2 and "cannot reach" in one_error_line(err)
    assert os.listdir(tmp_path) == []


# -- robot and demo folders: all or nothing ----------------------------------------------------
def test_robot_outputs_are_written_as_one(tmp_path, monkeypatch):
    """A robot run's CSV and figures are made in memory first: a figure that fails leaves no
    file, and a figure whose write fails leaves the old files as they were."""
    from types import SimpleNamespace

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import stableds.plotting as plotting
    from stableds.app import robot

    def figure(*_a, **_k):
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        return fig

    def broken(*_a, **_k):
        raise ValueError("the figure cannot be drawn")

    for name in ("plot_arm_paths_3d", "plot_joint_angles", "plot_distance"):
        monkeypatch.setattr(plotting, name, figure)
    monkeypatch.setattr(plotting, "plot_tracking", broken)
    monkeypatch.setattr(robot, "arm_runs_csv", lambda runs: "run,t\n1,0.0\n")
    runs = [SimpleNamespace(orientation_error=None)]
    folder = tmp_path / "runs"
    with pytest.raises(ValueError, match="cannot be drawn"):
        robot.write_arm_runs(runs, folder)
    assert not folder.exists() or sorted(os.listdir(folder)) == []
    monkeypatch.setattr(plotting, "plot_tracking", figure)
    written = robot.write_arm_runs(runs, folder)
    assert [p.name for p in written][0] == "runs.csv" and len(written) == 5
    old = {p.name: p.read_bytes() for p in folder.iterdir()}
    _disk_full_for(monkeypatch, lambda path: path.name == "tracking.png")
    monkeypatch.setattr(robot, "arm_runs_csv", lambda runs: "run,t\n2,0.5\n")
    with pytest.raises(WriteError, match="No space left"):
        robot.write_arm_runs(runs, folder, overwrite=True)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == old  # no temp file either


def test_demo_folder_is_replaced_only_when_complete(tmp_path, monkeypatch):
    """``stableds demo -o DIR`` stages its files: a run that fails half way leaves the old
    folder byte for byte; a complete ``--force`` run leaves no file of the earlier one."""
    from stableds.app import demo

    out = tmp_path / "demo"
    out.mkdir()
    (out / "old.txt").write_text("earlier run")

    def half(folder, progress, seed):
        (folder / "model.json").write_text("{}")
        raise RuntimeError("interrupted")

    monkeypatch.setattr(demo, "_run_demo", half)
    with pytest.raises(RuntimeError, match="interrupted"):
        demo.run_demo(out, overwrite=True)
    assert sorted(os.listdir(out)) == ["old.txt"]
    assert sorted(os.listdir(tmp_path)) == ["demo"]  # the staging folder is gone

    def complete(folder, progress, seed):
        (folder / "metrics.md").write_text("| metric |")
        return ["metrics.md"]

    monkeypatch.setattr(demo, "_run_demo", complete)
    with pytest.raises(FileExistsError):
        demo.run_demo(out)  # non-empty, no --force
    assert demo.run_demo(out, overwrite=True) == ["metrics.md"]
    assert sorted(os.listdir(out)) == ["metrics.md"]
    assert sorted(os.listdir(tmp_path)) == ["demo"]
