"""The resumable cell store knows its inputs: a cell is reused only when its configuration and
the digests of the data it was computed from are the current ones; a commit or XLA_FLAGS change
is reported; provenance records the environment and counts untracked files as dirty."""
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from pkd_jax.experiment import store as st
from pkd_jax.experiment.digests import array_digest, file_digest, files_digest, json_digest, splits_digest
from pkd_jax.experiment.store import CellStore, cell_commits, members_path, provenance, run_cells, side_files, write_members


# ----------------------------------------------------------------------------- a tiny arm
def _arm(root):
    """A synthetic recorded arm: two training files and a test file (CSV rows of numbers)."""
    real = root / "arm" / "real"
    real.mkdir(parents=True)
    (real / "train_1.csv").write_text("1,2\n3,4\n")
    (real / "train_2.csv").write_text("5,6\n")
    (real / "test.csv").write_text("7,8\n")
    return real


def _inputs(real):
    return {"train": files_digest([real / "train_2.csv", real / "train_1.csv"]), "test": file_digest(real / "test.csv")}


class Compute:
    """A fake training call: reads the arm's files (so its value follows the data) and counts calls."""

    def __init__(self, real):
        self.real, self.calls = real, []

    def __call__(self, key):
        self.calls.append(key)
        total = sum(float(x) for f in sorted(self.real.iterdir()) for x in f.read_text().replace("\n", ",").split(",") if x)
        return {"value": total, "key": key}


CELLS = [("ptm", {"seeds": 2}), ("pkd", {"seeds": 2, "lr": 1e-3})]


@pytest.fixture
def commit(monkeypatch):
    """The commit the store sees (no git call): set ``commit.sha`` to move HEAD."""
    class C:
        sha = "c0ffee0000000000000000000000000000000001"
    monkeypatch.setattr(st, "_commit", lambda cwd=None: C.sha)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    return C


def test_cells_are_reused_only_with_the_same_inputs(tmp_path, capsys, commit):
    real = _arm(tmp_path)
    out = tmp_path / "out"
    f = Compute(real)
    first = run_cells(CellStore(out, _inputs(real)), CELLS, f)
    assert f.calls == ["ptm", "pkd"] and first["ptm"]["value"] == 36.0
    cell = json.loads((out / "cells" / "ptm.json").read_text())
    assert cell["inputs"] == _inputs(real) and cell["config"] == {"seeds": 2}
    assert cell["provenance"]["commit"] == commit.sha

    capsys.readouterr()
    again = run_cells(CellStore(out, _inputs(real)), CELLS, f)
    assert f.calls == ["ptm", "pkd"] and again == first
    assert capsys.readouterr().out.count("finished earlier, reusing") == 2

    # the same size, other bytes: the test input changed, both cells are computed again
    (real / "test.csv").write_text("9,8\n")
    new = run_cells(CellStore(out, _inputs(real)), CELLS, f)
    log = capsys.readouterr().out
    assert f.calls == ["ptm", "pkd", "ptm", "pkd"] and new["ptm"]["value"] == 38.0
    assert log.count("inputs changed: test;") == 2 and "train" not in log.replace("train_", "")

    # a new training file: the train input changed
    (real / "train_3.csv").write_text("1\n")
    run_cells(CellStore(out, {**_inputs(real), "train": files_digest(real.glob("train_*.csv"))}), CELLS[:1], f)
    assert f.calls[-1] == "ptm" and "inputs changed: train;" in capsys.readouterr().out


def test_a_new_commit_or_other_xla_flags_are_reported_not_recomputed(tmp_path, capsys, commit, monkeypatch):
    real = _arm(tmp_path)
    out = tmp_path / "out"
    f = Compute(real)
    run_cells(CellStore(out, _inputs(real)), CELLS, f)
    old = commit.sha
    commit.sha = "beef000000000000000000000000000000000002"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    capsys.readouterr()
    done = run_cells(CellStore(out, _inputs(real)), CELLS, f)
    log = capsys.readouterr().out
    assert f.calls == ["ptm", "pkd"]
    assert log.count(f"computed at commit {old[:12]}, now {commit.sha[:12]}") == 2
    assert log.count("computed with XLA_FLAGS=unset, now '--xla_cpu_enable_fast_math=false'") == 2
    s = cell_commits(done)
    assert s["by_commit"] == {old: ["ptm", "pkd"]} and not s["mixed"]

    # one cell of another configuration is computed at the new commit: the result mixes two
    done = run_cells(CellStore(out, _inputs(real)), [CELLS[0], ("pkd", {"seeds": 2, "lr": 3e-3})], f)
    log = capsys.readouterr().out
    assert f.calls == ["ptm", "pkd", "pkd"] and "configuration changed: lr;" in log
    s = cell_commits(done)
    assert s["mixed"] and s["by_commit"] == {old: ["ptm"], commit.sha: ["pkd"]}
    assert "2 commits" in s["text"] and old[:12] in s["text"] and commit.sha[:12] in s["text"]
    assert "2 commits" in log                   # run_cells says so at the end too
    assert done["pkd"]["provenance"]["env"]["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false"


def test_recompute_and_corrupt_cells(tmp_path, capsys, commit):
    real = _arm(tmp_path)
    out = tmp_path / "out"
    f = Compute(real)
    store = CellStore(out, _inputs(real))
    run_cells(store, CELLS, f)
    capsys.readouterr()
    run_cells(store, CELLS, f, recompute=True)
    assert f.calls == ["ptm", "pkd"] * 2 and capsys.readouterr().out.count("recompute asked") == 2

    text = store.path("pkd").read_text()
    store.path("pkd").write_text(text[: len(text) // 3])
    done = run_cells(store, CELLS, f)
    log = capsys.readouterr().out
    assert f.calls[4:] == ["pkd"] and "is corrupt" in log and "could not be read; computing" in log
    assert done["pkd"]["inputs"] == _inputs(real)


def test_old_cells_without_inputs(tmp_path, capsys, commit):
    real = _arm(tmp_path)
    out = tmp_path / "out"
    (out / "cells").mkdir(parents=True)
    for key, config in CELLS:   # as the store wrote cells before it kept inputs
        (out / "cells" / f"{key}.json").write_text(json.dumps({"config": config, "value": -1.0,
                                                               "provenance": {"commit": commit.sha}}))
    f = Compute(real)
    done = run_cells(CellStore(out), CELLS, f)           # a study that gives no inputs: still valid
    assert f.calls == [] and done["ptm"]["value"] == -1.0
    assert CellStore(out).get("ptm", {"seeds": 2})["value"] == -1.0
    capsys.readouterr()
    done = run_cells(CellStore(out, _inputs(real)), CELLS, f)   # one that does: recomputed, and said why
    log = capsys.readouterr().out
    assert f.calls == ["ptm", "pkd"] and done["ptm"]["value"] == 36.0
    assert log.count("inputs not recorded") == 2
    # a cell that records inputs is not reused by a store that no longer gives them
    run_cells(CellStore(out), CELLS[:1], f)
    assert f.calls[-1] == "ptm" and "test (no longer given), train (no longer given)" in capsys.readouterr().out


def test_store_refuses_malformed_inputs_and_reserved_fields(tmp_path):
    with pytest.raises(ValueError, match="'data'.*digest must be a non-empty string"):
        CellStore(tmp_path, {"data": 3})
    with pytest.raises(ValueError, match="dict name -> digest"):
        CellStore(tmp_path, ["data"])
    with pytest.raises(ValueError, match="may not hold inputs"):
        CellStore(tmp_path).put("a", {"inputs": {}})


# ----------------------------------------------------------------------------- digests
def test_file_digest_follows_the_bytes(tmp_path):
    p = tmp_path / "a.bin"
    p.write_bytes(b"abcd")
    d1 = file_digest(p)
    p.write_bytes(b"abce")                     # same size, at once (same coarse mtime possible)
    d2 = file_digest(p)
    assert d1 != d2 and len(d1) == 64
    p.write_bytes(b"abcd")
    assert file_digest(p) == d1
    with pytest.raises(ValueError, match="cannot read"):
        file_digest(tmp_path / "missing")


def test_file_digest_caches_quiet_files(tmp_path, monkeypatch):
    p = tmp_path / "a.bin"
    p.write_bytes(b"x" * 100)
    quiet = p.stat().st_mtime - 60
    os.utime(p, (quiet, quiet))
    reads = []
    from pkd_jax.experiment import digests
    orig = digests._hash_file
    monkeypatch.setattr(digests, "_hash_file", lambda path: reads.append(path) or orig(path))
    # ctime is the time of utime, i.e. now: not yet quiet, so not cached
    file_digest(p), file_digest(p)
    assert len(reads) == 2
    monkeypatch.setattr(digests.time, "time", lambda: p.stat().st_ctime + 10)
    file_digest(p), file_digest(p)
    assert len(reads) == 3


def test_files_digest(tmp_path):
    real = _arm(tmp_path)
    files = sorted(real.iterdir())
    d = files_digest(files)
    assert files_digest(files[::-1]) == d == files_digest(map(str, files))
    moved = shutil.copytree(real, tmp_path / "elsewhere" / "real")
    assert files_digest(moved.iterdir()) == d                # names relative to the folder: content only
    (moved / "test.csv").rename(moved / "test2.csv")
    assert files_digest(moved.iterdir()) != d                # a renamed file
    assert files_digest(files[:2]) != d
    with pytest.raises(ValueError, match="not under the root"):
        files_digest(files, root=tmp_path / "elsewhere")


def test_splits_digest(tmp_path):
    real = _arm(tmp_path)
    sf = {"train": ((str(real / "train_1.csv"), 2), (str(real / "train_2.csv"), 1)), "test": ((str(real / "test.csv"), 1),)}
    d = splits_digest(sf)
    assert d == splits_digest({"test": sf["test"], "train": sf["train"]})
    assert d != splits_digest({**sf, "train": sf["train"][::-1]})          # the row order of a split
    assert d != splits_digest({**sf, "train": ((sf["train"][0][0], 1), sf["train"][1])})
    with pytest.raises(ValueError, match=r"\(path, rows\) pairs"):
        splits_digest({"train": (str(real / "train_1.csv"),)})


def test_array_and_json_digests():
    a = np.arange(6, dtype=np.float32)
    assert array_digest(a) == array_digest(a.copy())
    assert array_digest(a) != array_digest(a.reshape(2, 3))
    assert array_digest(a) != array_digest(a.view(np.int32))
    assert array_digest(a, a[:2]) != array_digest(a[:2], a)
    assert array_digest(a.reshape(2, 3).T) == array_digest(np.ascontiguousarray(a.reshape(2, 3).T))
    with pytest.raises(ValueError, match="dtype object"):
        array_digest(np.array([None, 1]))
    assert json_digest({"a": 1, "b": [1, 2]}) == json_digest({"b": (1, 2), "a": 1}) != json_digest({"a": 1, "b": [2, 1]})
    with pytest.raises(ValueError, match="not JSON-able"):
        json_digest({"a": float("nan")})


# ----------------------------------------------------------------------------- provenance
def _git(repo, *args):
    subprocess.run(["git", "-c", "user.email=t@example.com", "-c", "user.name=t", *args], cwd=repo, check=True,
                   capture_output=True)


def test_provenance_env_inputs_and_untracked_files(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / ".gitignore").write_text("results/\n")
    (repo / "code.py").write_text("x = 1\n")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "first")
    monkeypatch.setattr(st, "GIT_CWD", repo)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    monkeypatch.delenv("PKD_JAX_COMMIT", raising=False)
    (repo / "results").mkdir()
    (repo / "results" / "r.json").write_text("{}")           # ignored: not dirty
    p = provenance([], inputs={"data": "ab" * 32})
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    assert p["commit"] == head and p["dirty"] is False and p["dirty_files"] == []
    assert p["env"]["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2"
    assert p["inputs"] == {"data": "ab" * 32}
    (repo / "new_module.py").write_text("y = 2\n")           # untracked: dirty
    p = provenance([])
    assert p["dirty"] is True and p["dirty_files"] == ["new_module.py"] and p["dirty_count"] == 1
    assert "inputs" not in p
    for i in range(25):
        (repo / f"m{i}.py").write_text("")
    (repo / "code.py").write_text("x = 2\n")
    s = st.git_state()
    assert s["dirty_count"] == 27 and len(s["dirty_files"]) == 20 and "code.py" in s["dirty_files"]
    # not a checkout: the commit comes from the environment, dirtiness is unknown
    monkeypatch.setattr(st, "GIT_CWD", tmp_path / "arm_less")
    (tmp_path / "arm_less").mkdir()
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    monkeypatch.setenv("PKD_JAX_COMMIT", "f" * 40)
    s = st.git_state()
    assert s["commit"] == "f" * 40 and s["dirty"] is None


def test_run_cells_records_the_provenance_it_is_given_or_one_taken_before_computing(tmp_path, monkeypatch):
    from pkd_jax.experiment import store as st
    taken = []
    monkeypatch.setattr(st, "provenance", lambda *a, **k: taken.append(len(calls)) or {"commit": f"c{len(taken)}"})
    calls = []

    def compute(key):
        calls.append(key)
        return {"v": key}

    got = st.run_cells(st.CellStore(tmp_path / "a"), [("x", {}), ("y", {})], compute)
    assert taken == [0]                                   # once, before the first cell was computed
    assert got["x"]["provenance"] == got["y"]["provenance"] == {"commit": "c1"}
    got = st.run_cells(st.CellStore(tmp_path / "b"), [("x", {})], compute, prov={"commit": "start"})
    assert got["x"]["provenance"] == {"commit": "start"} and taken == [0]


def test_a_cell_stored_under_a_renamed_field_is_reused(tmp_path, capsys, commit):
    """A cell whose TrainConfig record says "method" (the field's former name) is the cell of
    the same record under "objective"; a "method" that names no objective (a row name) stays."""
    from pkd_jax.core.train import TrainConfig, config_record
    real = _arm(tmp_path)
    f = Compute(real)
    store = CellStore(tmp_path / "out", _inputs(real))
    conf = {"seeds": 2, "cfg": config_record(TrainConfig(objective="lfs", max_epochs=7)), "meta": {"method": "LfS"}}
    assert conf["cfg"] == {"objective": "lfs", "max_epochs": 7}
    run_cells(store, [("lfs", conf)], f)
    stored = json.loads(store.path("lfs").read_text())
    stored["config"]["cfg"] = {"method": "lfs", "max_epochs": 7}        # as written before the rename
    store.path("lfs").write_text(json.dumps(stored))
    run_cells(store, [("lfs", conf)], f)
    assert f.calls == ["lfs"], "the renamed cell was recomputed"
    assert st.current_names({"cfg": [{"method": "pkd"}], "meta": {"method": "LfS"}}) == \
        {"cfg": [{"objective": "pkd"}], "meta": {"method": "LfS"}}
    changed = {"seeds": 2, "cfg": {"objective": "pkd", "max_epochs": 7}, "meta": {"method": "LfS"}}
    run_cells(store, [("lfs", changed)], f)                         # another objective: recomputed
    assert f.calls == ["lfs", "lfs"]


def test_a_members_file_round_trips_and_a_changed_one_is_refused(tmp_path):
    """write_members / read_members: the arrays come back by prefix; with the written digest a
    file holding other arrays (or a damaged one) reads as None, so its cell is recomputed."""
    a = {"pred_N40": np.arange(6, dtype=np.float32).reshape(2, 3), "teacher_N40": np.ones(3), "leaf0": np.zeros(2)}
    p = st.members_path(tmp_path, "PKD")
    assert p == tmp_path / "members" / "PKD.npz"
    digest = st.write_members(p, a)
    got = st.read_members(p, "pred_", digest=digest)
    assert list(got) == ["N40"] and np.array_equal(got["N40"], a["pred_N40"])
    assert set(st.read_members(p)) == set(a)
    st.write_members(p, {**a, "pred_N40": a["pred_N40"] + 1})
    assert st.read_members(p, digest=digest) is None and st.read_members(p) is not None
    p.write_bytes(p.read_bytes()[:40])
    assert st.read_members(p) is None and st.read_members(tmp_path / "none.npz") is None


def test_a_cell_is_stale_when_its_members_file_or_a_side_file_is_missing_or_differs(tmp_path):
    """The store owns the files kept beside a cell: the members file whose digest the cell
    records (write_members) and its side files ({path under out: file digest}); a cell is reused
    only while they are there and unchanged."""
    store = CellStore(tmp_path, {"data": "d1"})
    digest = write_members(members_path(tmp_path, "a"), {"x": np.arange(3.0)})
    model = tmp_path / "models" / "m.npz"
    model.parent.mkdir()
    model.write_bytes(b"model")
    store.put("a", {"members_digest": digest, "side_files": side_files(tmp_path, [model])}, {"k": 1})
    cell, why = store.lookup("a", {"k": 1})
    assert why is None and cell["side_files"] == {"models/m.npz": file_digest(model)}
    write_members(members_path(tmp_path, "a"), {"x": np.arange(4.0)})          # other arrays
    assert "holds other arrays" in store.lookup("a", {"k": 1})[1]
    members_path(tmp_path, "a").unlink()
    assert "members file" in store.lookup("a", {"k": 1})[1] and "missing" in store.lookup("a", {"k": 1})[1]
    write_members(members_path(tmp_path, "a"), {"x": np.arange(3.0)})
    assert store.lookup("a", {"k": 1})[1] is None                              # the same arrays again: reusable
    model.write_bytes(b"other")
    assert "differs" in store.lookup("a", {"k": 1})[1]
    model.unlink()
    assert "side file" in store.lookup("a", {"k": 1})[1] and store.get("a", {"k": 1}) is None
    with pytest.raises(ValueError, match="not under the cell store's folder"):
        side_files(tmp_path / "sub", [tmp_path / "x"])
