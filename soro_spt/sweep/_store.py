r"""The chunk store of a sweep: ``sweep.json``, the chunk files, fingerprints, resume.

A sweep is identified by the fingerprint of its parameters and metadata. Each
finished chunk is one ``chunk_XXXXX.npz`` holding its members' results, their
indices (``__members__``) and the fingerprint, written atomically with mode
0644. A file that cannot be read, is incomplete or carries another fingerprint
is never trusted: its members count as missing.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import time
import warnings
from typing import Any, Callable

import jax
import numpy as np

__all__ = ["CHUNK", "META", "fingerprint", "atomic_write", "prepare_dir", "read_chunk",
           "scan_dir", "write_chunk", "read_decided"]

CHUNK = "chunk_{:05d}.npz"
CHUNK_NAME = re.compile(r"^chunk_(\d+)\.npz$")
META = "sweep.json"
FILE_MODE = 0o644  # readable by the other processes (and users) sharing the folder


def fingerprint(params, metadata) -> str:
    h = hashlib.sha256()
    for k in sorted(params):
        a = np.ascontiguousarray(np.asarray(params[k], dtype=float))
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(metadata, sort_keys=True, default=str).encode())
    return h.hexdigest()


def tree_digest(tree) -> str:
    """A short digest of a pytree's structure and array values (e.g. a controller: part
    of a sweep's metadata, so that a changed one is a new sweep, never a stale resume)."""
    import equinox as eqx

    leaves, treedef = jax.tree_util.tree_flatten(eqx.filter(tree, eqx.is_array))
    h = hashlib.sha256(str(treedef).encode())
    for x in leaves:
        h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
    return h.hexdigest()[:16]


def atomic_write(path: str, write: Callable[[Any], None], mode="wb"):
    d = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, FILE_MODE)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def versions():
    import diffrax
    import equinox

    from .. import __version__

    return {"soro_spt": __version__, "jax": jax.__version__, "diffrax": diffrax.__version__,
            "equinox": equinox.__version__, "numpy": np.__version__}


def read_record(meta_path):
    """``sweep.json`` as a dict; ``None`` when it is missing or unreadable."""
    try:
        with open(meta_path) as f:
            record = json.load(f)
        return record if isinstance(record, dict) else None
    except (OSError, ValueError):
        return None


def prepare_dir(out_dir, params, metadata, n):
    """Check (or write) ``sweep.json``; returns the sweep's fingerprint. A folder
    whose ``sweep.json`` carries another fingerprint holds a different sweep and is
    refused."""
    os.makedirs(out_dir, exist_ok=True)
    fp = fingerprint(params, metadata)
    meta_path = os.path.join(out_dir, META)
    old = read_record(meta_path)
    if old is not None and old.get("fingerprint") != fp:
        raise ValueError(
            f"out_dir {out_dir!r} holds a different sweep (other parameters or metadata); "
            f"expected fingerprint {fp[:12]}, found {str(old.get('fingerprint'))[:12]}. "
            "Use a new folder or delete it.")
    if jax.process_index() == 0 and old is None:
        if os.path.exists(meta_path):
            warnings.warn(f"{meta_path!r} could not be read; it is rewritten, and only chunk "
                          "files carrying this sweep's fingerprint are reused", stacklevel=3)
        record = {
            "fingerprint": fp,
            "members": n,
            "params": {k: np.asarray(v).tolist() for k, v in params.items()},
            "metadata": metadata,
            "versions": versions(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        atomic_write(meta_path, lambda f: json.dump(record, f, indent=1, default=str), "w")
    return fp


def read_chunk(path, fp, n):
    """``(member indices, results)`` of a chunk file of this sweep, or ``None`` for a
    file that cannot be read, is incomplete or belongs to another sweep: its
    members are recomputed, never trusted. Any read failure counts (truncated
    or garbage files raise ``zipfile.BadZipFile``, ``EOFError``, ``OSError``,
    ``ValueError``, ...)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            if "__members__" not in names or str(z["__fingerprint__"]) != fp:
                return None
            idx = np.asarray(z["__members__"])
            res = {k: np.asarray(z[k]) for k in names if not k.startswith("__")}
    except Exception:  # noqa: BLE001 - every read failure means "recompute"
        return None
    if (idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer)
            or idx.min() < 0 or idx.max() >= n or np.unique(idx).size != idx.size
            or not res or any(np.ndim(v) < 1 or len(v) != idx.size for v in res.values())):
        return None
    return idx.astype(np.int64), res


def scan_dir(out_dir, fp, n):
    """Process 0's view of the folder: ``source[i]`` = number of a readable chunk
    file holding member ``i`` (-1: missing), the loaded files, the next free
    chunk number and the names of the files ignored."""
    numbered = []
    for name in os.listdir(out_dir):
        m = CHUNK_NAME.match(name)
        if m:
            numbered.append((int(m.group(1)), name))
    numbered.sort()
    source = np.full(n, -1, np.int64)
    loaded, ignored, keys = {}, [], None
    for number, name in numbered:
        got = read_chunk(os.path.join(out_dir, name), fp, n)
        if got is not None and keys is not None and set(got[1]) != keys:
            got = None  # written by another member function under the same metadata
        if got is None:
            ignored.append(name)
            continue
        keys = set(got[1])
        idx, res = got
        new = source[idx] < 0
        if np.any(new):
            source[idx[new]] = number
            loaded[number] = got
    nxt = numbered[-1][0] + 1 if numbered else 0
    return source, loaded, nxt, ignored


def write_chunk(out_dir, number, results, members, fp):
    """Write chunk ``number`` (``results`` of the members ``members``)."""
    arrays = dict(results, __fingerprint__=np.array(fp), __members__=members.astype(np.int64))
    atomic_write(os.path.join(out_dir, CHUNK.format(number)), lambda f: np.savez(f, **arrays))


def read_decided(out_dir, numbers, fp, n):
    """The chunk files process 0 chose, read by another process; a file it cannot
    read means the folder is not shared."""
    loaded = {}
    for number in numbers:
        path = os.path.join(out_dir, CHUNK.format(number))
        got = read_chunk(path, fp, n)
        if got is None:
            raise RuntimeError(
                f"chunk file {path!r} could not be read by process {jax.process_index()}: "
                "multi-process sweeps need out_dir on a shared filesystem")
        loaded[number] = got
    return loaded
