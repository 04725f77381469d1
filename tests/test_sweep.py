"""Sweep infrastructure: vmap == map == loop, sharding and processes change nothing, resume
after a kill, with another chunk size, or over unreadable chunk files."""

import json
import os
import socket
import stat
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from soro_spt.sweep import batch_size, default_chunk_size, grid, members, sweep
from soro_spt.sweep._store import fingerprint as _fingerprint

sys.path.insert(0, os.path.dirname(__file__))
from sweep_worker import oscillator_member, params  # noqa: E402

WORKER = os.path.join(os.path.dirname(__file__), "sweep_worker.py")
ROOT = os.path.join(os.path.dirname(__file__), "..")


def _closed_form(kp, kd, t=2.0):
    """Underdamped/overdamped x(t) of x'' + kd x' + kp x = 0, x(0)=1, x'(0)=0."""
    disc = kd**2 / 4 - kp
    a = -kd / 2
    if disc < 0:
        w = np.sqrt(-disc)
        return np.exp(a * t) * (np.cos(w * t) - a / w * np.sin(w * t))
    r = np.sqrt(disc)
    r1, r2 = a + r, a - r
    return (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1)


def _run(args, env=None, timeout=240):
    e = dict(os.environ)
    e.pop("XLA_FLAGS", None)
    e.update(env or {})
    return subprocess.run([sys.executable, WORKER, *args], env=e, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def reference():
    """The in-process, one-device vmapped sweep (no output folder)."""
    return sweep(oscillator_member, params(), chunk_size=4, progress=False, layout="vmap")


@pytest.fixture(scope="module")
def mapped():
    """The same with the ``lax.map`` layout (what the folder tests below resume)."""
    return sweep(oscillator_member, params(), chunk_size=4, progress=False, layout="map")


META = {"model": "oscillator"}


def _sweep_in(folder, **kw):
    kw = {"chunk_size": 4, "layout": "map", "progress": False, **kw}
    return sweep(oscillator_member, params(), out_dir=str(folder), metadata=META, **kw)


def _chunk_files(folder):
    return sorted(f for f in os.listdir(folder) if f.startswith("chunk_"))


def test_grid_and_batch_errors():
    g = grid(kp=[1, 2], kd=[3, 4, 5])
    assert g["kp"].tolist() == [1, 1, 1, 2, 2, 2] and g["kd"].tolist() == [3, 4, 5, 3, 4, 5]
    assert batch_size(g) == 6 and len(list(members(g))) == 6
    with pytest.raises(ValueError, match="grid axis 'kp'"):
        grid(kp=[])
    with pytest.raises(ValueError, match="leading batch axis"):
        batch_size({"kp": np.ones(3), "kd": np.ones(4)})
    with pytest.raises(ValueError, match="chunk_size"):
        sweep(lambda m: m, g, chunk_size=0, progress=False)
    with pytest.raises(ValueError, match="layout"):
        sweep(lambda m: m, g, layout="pmap", progress=False)
    with pytest.raises(ValueError, match="distinct devices"):
        sweep(lambda m: m, g, devices=jax.devices() * 2, progress=False)


def test_vmapped_sweep_matches_loop_and_closed_form(reference):
    p = params()
    single = jax.jit(oscillator_member)
    for i, m in enumerate(members(p)):
        one = single({k: jnp.asarray(v) for k, v in m.items()})
        # Same arithmetic per member, batched: equal to round-off of the
        # adaptive controller's (member-wise) step decisions.
        np.testing.assert_allclose(reference["x"][i], one["x"], rtol=1e-12, atol=1e-14)
        assert reference["steps"][i] == one["steps"]
        np.testing.assert_allclose(reference["x"][i], _closed_form(m["kp"], m["kd"]), atol=1e-8)
    assert np.all(reference["status"] == 0)


def test_one_bad_member_does_not_poison_the_batch():
    p = {"kp": np.array([4.0, 1e9, 9.0]), "kd": np.array([1.0, 0.0, 3.0])}  # member 1: too stiff
    res = sweep(oscillator_member, p, progress=False)
    assert res["status"][1] != 0
    assert np.all(res["status"][[0, 2]] == 0)
    for i in (0, 2):
        np.testing.assert_allclose(res["x"][i], _closed_form(p["kp"][i], p["kd"][i]), atol=1e-8)


def test_map_layout_equals_vmap_layout(reference, mapped):
    assert reference.info["layout"] == "vmap" and mapped.info["layout"] == "map"
    np.testing.assert_allclose(mapped["x"], reference["x"], rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(mapped["steps"], reference["steps"])
    np.testing.assert_array_equal(mapped["status"], reference["status"])
    # A failing member fails alone in the loop over members too.
    p = {"kp": np.array([4.0, 1e9, 9.0]), "kd": np.array([1.0, 0.0, 3.0])}
    res = sweep(oscillator_member, p, progress=False, layout="map", chunk_size=2)
    assert res["status"][1] != 0 and np.all(res["status"][[0, 2]] == 0)
    for i in (0, 2):
        np.testing.assert_allclose(res["x"][i], _closed_form(p["kp"][i], p["kd"][i]), atol=1e-8)


def test_default_chunk_size_and_progress_per_member(mapped, capsys):
    res = sweep(oscillator_member, params(), progress=True)
    assert default_chunk_size() == 4 * len(jax.devices())
    assert res.info["chunk_size"] == 4 * len(jax.devices()) < batch_size(params())
    assert len(res.info["computed_chunks"]) == -(-15 // res.info["chunk_size"])
    err = capsys.readouterr().err
    assert "15/15" in err and "member" in err  # the bar counts members
    np.testing.assert_allclose(res["x"], mapped["x"], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("layout", ["vmap", "map"])
def test_two_host_devices_equal_one(reference, tmp_path, layout):
    out = tmp_path / "r.json"
    proc = _run([str(out), str(tmp_path / "sw"), "--layout", layout],
                env={"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert len(r["info"]["devices"]) == 2
    assert r["info"]["layout"] == layout
    assert r["info"]["chunk_size"] == 8 and r["info"]["computed_chunks"] == [0, 1]
    np.testing.assert_allclose(r["x"], reference["x"], rtol=1e-12, atol=1e-14)


@pytest.mark.slow
def test_two_processes_equal_one(reference, tmp_path):
    out, port = tmp_path / "r.json", _free_port()
    e = dict(os.environ)
    e.pop("XLA_FLAGS", None)
    cmd = lambda i: [sys.executable, WORKER, str(out), str(tmp_path / "sw"),  # noqa: E731
                     "--process", str(i), "--port", str(port)]
    p1 = subprocess.Popen(cmd(1), env=e, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p0 = subprocess.run(cmd(0), env=e, cwd=ROOT, capture_output=True, text=True, timeout=240)
    _, err1 = p1.communicate(timeout=240)
    assert p0.returncode == 0, p0.stderr[-3000:]
    assert p1.returncode == 0, err1[-3000:]
    for path in (out, tmp_path / "r.json.1"):
        r = json.loads(path.read_text())
        assert r["info"]["processes"] == 2 and len(r["info"]["devices"]) == 2
        np.testing.assert_allclose(r["x"], reference["x"], rtol=1e-12, atol=1e-14)
    # Resumed by two processes with another chunk size: both load every member
    # (process 0 decides, process 1 reads the shared folder), none is recomputed.
    p1 = subprocess.Popen(cmd(1) + ["--chunk-size", "3"], env=e, cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p0 = subprocess.run(cmd(0) + ["--chunk-size", "3"], env=e, cwd=ROOT, capture_output=True,
                        text=True, timeout=240)
    _, err1 = p1.communicate(timeout=240)
    assert p0.returncode == 0, p0.stderr[-3000:]
    assert p1.returncode == 0, err1[-3000:]
    for path in (out, tmp_path / "r.json.1"):
        r = json.loads(path.read_text())
        assert r["info"]["computed_members"] == [] and r["info"]["loaded_members"] == list(range(15))
        np.testing.assert_allclose(r["x"], reference["x"], rtol=1e-12, atol=1e-14)


def test_kill_and_resume(reference, tmp_path):
    sw = tmp_path / "sw"
    out = tmp_path / "r.json"
    killed = _run([str(out), str(sw), "--crash-after", "1", "--chunk-size", "4"])
    assert killed.returncode == 17 and not out.exists()
    done = sorted(f for f in os.listdir(sw) if f.startswith("chunk_"))
    assert done == ["chunk_00000.npz", "chunk_00001.npz"]  # finished chunks survived the kill
    stamps = {f: os.stat(sw / f).st_mtime_ns for f in done}
    resumed = _run([str(out), str(sw), "--chunk-size", "4"])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["info"]["loaded_chunks"] == [0, 1] and r["info"]["computed_chunks"] == [2, 3]
    assert {f: os.stat(sw / f).st_mtime_ns for f in done} == stamps  # not recomputed
    np.testing.assert_allclose(r["x"], reference["x"], rtol=1e-12, atol=1e-14)
    # Pointing the same folder at a different sweep is refused, nothing is overwritten.
    with pytest.raises(ValueError, match="holds a different sweep"):
        sweep(oscillator_member, {k: v[:3] for k, v in params().items()}, out_dir=str(sw),
              chunk_size=4, metadata={"model": "oscillator"}, progress=False)


def test_unreadable_chunk_files_are_recomputed(mapped, tmp_path):
    sw = tmp_path / "sw"
    first = _sweep_in(sw)
    assert first.info["computed_chunks"] == [0, 1, 2, 3]
    assert _chunk_files(sw) == [f"chunk_{i:05d}.npz" for i in range(4)]
    # Chunk 0 truncated (zipfile.BadZipFile), 1 garbage, 2 empty (EOFError); 3 intact.
    data = (sw / "chunk_00000.npz").read_bytes()
    (sw / "chunk_00000.npz").write_bytes(data[: len(data) // 2])
    (sw / "chunk_00001.npz").write_bytes(np.random.default_rng(0).bytes(len(data)))
    (sw / "chunk_00002.npz").write_bytes(b"")
    with pytest.warns(UserWarning, match="ignored unreadable"):
        res = _sweep_in(sw)
    assert res.info["ignored_files"] == [f"chunk_{i:05d}.npz" for i in range(3)]
    assert res.info["loaded_chunks"] == [3] and res.info["loaded_members"] == [12, 13, 14]
    assert res.info["computed_members"] == list(range(12))
    assert res.info["computed_chunks"] == [4, 5, 6]  # new files; the bad ones are left alone
    np.testing.assert_array_equal(res["x"], mapped["x"])
    np.testing.assert_array_equal(res["steps"], mapped["steps"])
    # A third run trusts only the readable files and computes nothing.
    with pytest.warns(UserWarning, match="ignored unreadable"):
        again = _sweep_in(sw)
    assert again.info["computed_members"] == [] and again.info["loaded_chunks"] == [3, 4, 5, 6]
    np.testing.assert_array_equal(again["x"], mapped["x"])


def test_foreign_chunk_file_is_not_trusted(mapped, tmp_path):
    sw = tmp_path / "sw"
    _sweep_in(sw)
    # A well-formed chunk file of another sweep (other fingerprint) in place of chunk 1.
    path = sw / "chunk_00001.npz"
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["x"] = arrays["x"] + 1.0
    arrays["__fingerprint__"] = np.array("0" * 64)
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.warns(UserWarning, match="ignored unreadable or foreign"):
        res = _sweep_in(sw)
    assert res.info["computed_members"] == [4, 5, 6, 7]
    np.testing.assert_array_equal(res["x"], mapped["x"])


def test_chunk_size_is_not_part_of_the_sweep(mapped, tmp_path):
    sw = tmp_path / "sw"

    class Stop(Exception):
        pass

    def stop_after_three(i, chunk):
        if i == 2:
            raise Stop

    with pytest.raises(Stop):
        _sweep_in(sw, chunk_size=2, on_chunk=stop_after_three)
    assert _chunk_files(sw) == ["chunk_00000.npz", "chunk_00001.npz", "chunk_00002.npz"]
    stamps = {f: os.stat(sw / f).st_mtime_ns for f in _chunk_files(sw)}

    seen = []
    res = _sweep_in(sw, chunk_size=3, on_chunk=lambda i, c: seen.append((i, c.members.tolist())))
    # Members 0-5 were finished (chunks of 2): only 6-14 run, in chunks of 3.
    assert seen == [(3, [6, 7, 8]), (4, [9, 10, 11]), (5, [12, 13, 14])]
    assert res.info["loaded_members"] == list(range(6)) and res.info["loaded_chunks"] == [0, 1, 2]
    assert res.info["computed_members"] == list(range(6, 15))
    assert {f: os.stat(sw / f).st_mtime_ns for f in stamps} == stamps
    for k in mapped:
        np.testing.assert_array_equal(res[k], mapped[k], err_msg=k)

    # Any other chunking (and layout) reuses everything.
    seen.clear()
    res5 = _sweep_in(sw, chunk_size=5, layout="vmap",
                     on_chunk=lambda i, c: seen.append(i))
    assert seen == [] and res5.info["computed_members"] == []
    assert res5.info["loaded_members"] == list(range(15))
    for k in mapped:
        np.testing.assert_array_equal(res5[k], mapped[k], err_msg=k)
    # The identity is parameters + metadata: other metadata is another sweep.
    with pytest.raises(ValueError, match="holds a different sweep"):
        sweep(oscillator_member, params(), out_dir=str(sw), metadata={"model": "other"},
              progress=False)


def test_files_are_shared_readable(tmp_path):
    sw = tmp_path / "sw"
    old = os.umask(0o077)  # even under a strict umask: the mode is set explicitly
    try:
        _sweep_in(sw)
    finally:
        os.umask(old)
    names = sorted(os.listdir(sw))
    assert names == ["chunk_00000.npz", "chunk_00001.npz", "chunk_00002.npz", "chunk_00003.npz",
                     "sweep.json"]  # and no temporary files left
    for name in names:
        assert stat.S_IMODE(os.stat(sw / name).st_mode) == 0o644, name


def test_unreadable_metadata_is_rewritten(mapped, tmp_path):
    sw = tmp_path / "sw"
    _sweep_in(sw)
    (sw / "sweep.json").write_text('{"fingerprint": "trunc')
    with pytest.warns(UserWarning, match="could not be read"):
        res = _sweep_in(sw)
    assert res.info["computed_members"] == []  # the chunk files carry their own fingerprint
    record = json.loads((sw / "sweep.json").read_text())
    assert record["fingerprint"] == _fingerprint(params(), META)
    np.testing.assert_array_equal(res["x"], mapped["x"])


def test_folder_in_the_0_1_0_chunk_format_is_refused(reference, tmp_path):
    """Chunk files without member indices (chunk i = members [i cs, (i + 1) cs), the
    chunk size recorded in sweep.json and part of the fingerprint; version 0.1.0) are
    no longer read: the folder is another sweep, refused, and nothing in it changes."""
    sw = tmp_path / "sw"
    sw.mkdir()
    p, cs = params(), 4
    old_fp = _fingerprint(p, {"metadata": META, "chunk_size": cs})
    record = json.dumps({"fingerprint": old_fp, "chunk_size": cs})
    (sw / "sweep.json").write_text(record)
    for i in (0, 1):
        sl = slice(i * cs, (i + 1) * cs)
        np.savez(sw / f"chunk_{i:05d}.npz", __fingerprint__=np.array(old_fp),
                 **{k: np.asarray(v)[sl] for k, v in reference.items()})
    stamps = {f: os.stat(sw / f).st_mtime_ns for f in os.listdir(sw)}
    with pytest.raises(ValueError, match="holds a different sweep"):
        _sweep_in(sw, chunk_size=3)
    assert (sw / "sweep.json").read_text() == record
    assert {f: os.stat(sw / f).st_mtime_ns for f in os.listdir(sw)} == stamps