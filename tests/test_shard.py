"""Sweeps as job arrays (issue 34): `ukjax sweep --shard I/N` and `ukjax merge`. The merged
folder's files are byte for byte those of one uninterrupted run; a shard is retried alone; bad
shard strings, mixed, repeated, missing and damaged shards are one line, exit 2, nothing written."""
import json
import os
import shutil

import numpy as np
import pytest

from ukjax import cli
from ukjax.app import merge as app_merge
from ukjax.app import shard as app_shard
from ukjax.app import sweep as app_sweep

SPEC = """
[sweep]
trajectory = "circle"
controller = "arc"
T = 0.4
dt = 1e-3
[fixed]
t_s = 0.2
[grid]
k_a = { start = 0.5, stop = 8.0, num = 3, scale = "log" }
k_b = [0.01, 0.1]
k_c = [2.0, 5000.0]
[random]
n = 2
seed = 3
dm = { uniform = [0.0, 2.0] }
[[heatmap]]
name = "emax"
x = "k_a"
y = "k_b"
metric = "e_max"
at = { k_c = 2.0 }
best = "min"
"""
#: the files of a finished sweep that must be the same bytes (meta.json has times and hosts)
SAME = ("results.npz", "results.csv", "results.nc", "explore.html", "emax.png", "spec.toml")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One uninterrupted run and the same sweep as 3 shards (24 rollouts, 6 chunks of 4), merged."""
    d = tmp_path_factory.mktemp("shard")
    spec = d / "spec.toml"
    spec.write_text(SPEC)
    full = app_sweep.run_spec(str(spec), str(d / "full"), chunk=2, progress=False)
    shards = [app_sweep.run_spec(str(spec), str(d / f"s{i}"), chunk=2, progress=False, shard=(i, 3))
              for i in (1, 2, 3)]
    merged = app_merge.merge([str(d / f"s{i}") for i in (3, 1, 2)], str(d / "merged"))  # any order
    return d, full, shards, merged


def _main(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_blocks_cover_every_chunk_once():
    for c in (1, 2, 5, 6, 17, 100):
        for n in range(1, c + 1):
            blocks = [app_shard.chunk_block((i, n), c) for i in range(1, n + 1)]
            assert [k for b in blocks for k in b] == list(range(c)), (c, n)
            assert all(len(b) >= 1 for b in blocks)


def test_merge_is_one_uninterrupted_run_bit_for_bit(runs):
    d, full, shards, merged = runs
    assert [s.meta["chunks"] for s in shards] == [[0, 2], [2, 4], [4, 6]]
    assert sum(s.meta["computed_rollouts"] for s in shards) == full.meta["rollouts"] == 24
    for s in (d / "s1", d / "s2", d / "s3"):  # a shard holds chunks, no results
        assert sorted(os.listdir(s / "chunks"))[-1] == "state.json"
        assert not (s / "results.npz").exists() and (s / "shard.json").exists()
    for name in SAME:
        assert (d / "merged" / name).read_bytes() == (d / "full" / name).read_bytes(), name
    m = json.loads((d / "merged" / "meta.json").read_text())
    f = json.loads((d / "full" / "meta.json").read_text())
    assert m["dt_check"] == f["dt_check"] and m["fingerprint"] == f["fingerprint"]
    assert m["computed_rollouts"] == 0 and [s["shard"] for s in m["merged_from"]] == [[1, 3], [2, 3], [3, 3]]
    # the merged folder is a sweep folder: --resume runs nothing, explore rewrites its page
    again = app_sweep.run_spec(str(d / "spec.toml"), str(d / "merged"), chunk=2, progress=False, resume=True)
    assert again.meta["computed_rollouts"] == 0


def test_a_shard_is_retried_alone(runs, tmp_path):
    d, _, shards, _ = runs
    s2 = tmp_path / "s2"
    shutil.copytree(d / "s2", s2)
    os.remove(s2 / "chunks" / "chunk_000003.npz")
    os.remove(s2 / "shard.json")
    res = app_sweep.run_spec(str(d / "spec.toml"), str(s2), chunk=2, progress=False, shard=(2, 3), resume=True)
    assert res.meta["computed_rollouts"] == 4  # the lost chunk only
    assert (s2 / "chunks" / "chunk_000003.npz").read_bytes() == (d / "s2" / "chunks" / "chunk_000003.npz").read_bytes()
    # a folder of one shard is not run as another, nor as the whole sweep
    with pytest.raises(ValueError, match="--shard"):
        app_sweep.run_spec(str(d / "spec.toml"), str(s2), chunk=2, progress=False, shard=(1, 3))
    with pytest.raises(ValueError):
        app_sweep.run_spec(str(d / "spec.toml"), str(s2), chunk=2, progress=False)


@pytest.mark.parametrize("shard", ["3/2", "0/0", "a/b", "1/0", "0/3", "1/", "2/3/4", "1/100"])
def test_bad_shard_one_line_exit_2_nothing_written(runs, capsys, tmp_path, shard):
    d = runs[0]
    out = tmp_path / "out"
    code, _, err = _main(["sweep", str(d / "spec.toml"), "--out", str(out), "--shard", shard, "--chunk", "2"], capsys)
    assert code == 2 and err.count("\n") == 1 and "--shard" in err, err
    assert not out.exists()


def test_shard_with_distributed_is_refused(runs, capsys, tmp_path):
    out = tmp_path / "out"
    code, _, err = _main(["sweep", str(runs[0] / "spec.toml"), "--out", str(out), "--shard", "1/2", "--distributed"],
                         capsys)
    assert code == 2 and err.count("\n") == 1 and "--shard and --distributed" in err, err
    assert not out.exists()


def _bad_merge(capsys, dirs, out, match):
    code, _, err = _main(["merge", *map(str, dirs), "--out", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("ukjax merge: error:"), err
    assert match in err, err
    assert not out.exists()  # nothing written


def test_merge_refuses_mixed_repeated_missing_and_damaged_shards(runs, capsys, tmp_path):
    d = runs[0]
    s1, s2, s3 = (d / f"s{i}" for i in (1, 2, 3))
    out = tmp_path / "out"
    _bad_merge(capsys, [s1, s2], out, "3/3 is missing")
    _bad_merge(capsys, [s1, s2, s2, s3], out, "2/3 is given twice")
    _bad_merge(capsys, [s1, s2, tmp_path], out, "no finished shard")
    # another spec's shard
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("T = 0.4", "T = 0.3"))
    o3 = tmp_path / "o3"
    app_sweep.run_spec(str(other), str(o3), chunk=2, progress=False, shard=(3, 3))
    _bad_merge(capsys, [s1, s2, o3], out, "different sweeps")
    # another split of the same sweep (N = 2): a shard of 2 does not join shards of 3
    t2 = tmp_path / "t2"
    app_sweep.run_spec(str(d / "spec.toml"), str(t2), chunk=2, progress=False, shard=(2, 2))
    _bad_merge(capsys, [s1, s2, t2], out, "one of 3 shards")
    # a damaged chunk (cut short; a value changed under its checksum), a missing chunk, a damaged shard.json
    bad = tmp_path / "bad"
    shutil.copytree(s2, bad)
    chunk = bad / "chunks" / "chunk_000002.npz"
    good = chunk.read_bytes()
    chunk.write_bytes(good[:-200])
    _bad_merge(capsys, [s1, bad, s3], out, "is damaged")
    with np.load(s2 / "chunks" / "chunk_000002.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["e_rms"] = arrays["e_rms"] * (1 + 1e-12)
    np.savez(chunk, **arrays)
    _bad_merge(capsys, [s1, bad, s3], out, "checksum mismatch")
    os.remove(chunk)
    _bad_merge(capsys, [s1, bad, s3], out, "is missing")
    shutil.copy(s2 / "chunks" / "chunk_000002.npz", chunk)
    (bad / "shard.json").write_text("{not json")
    _bad_merge(capsys, [s1, bad, s3], out, "is damaged")


def test_merge_command_writes_the_folder(runs, capsys, tmp_path):
    d = runs[0]
    out = tmp_path / "m"
    code, text, err = _main(["merge", str(d / "s1"), str(d / "s2"), str(d / "s3"), "--out", str(out)], capsys)
    assert code == 0, err
    assert "merged 3 shards" in text
    for name in SAME:
        assert (out / name).read_bytes() == (d / "full" / name).read_bytes(), name
