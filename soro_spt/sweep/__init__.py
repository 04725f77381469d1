r"""Batch sweeps over members, sharded over every device, resumable member by member.

A sweep evaluates ``member_fn(params) -> dict of arrays`` for every member of a
batch of parameters (a dict of arrays with a leading batch axis, e.g. a
``Kp x Kd`` grid). The members still missing are cut into chunks; each chunk is

- padded to a fixed size, a multiple of the device count (repeating its last
  member, so that padding runs valid parameters and is discarded afterwards):
  one compilation per sweep,
- laid out on a 1-D :class:`jax.sharding.Mesh` over the devices (default: every
  local device of every process) and evaluated by one jitted kernel in which
  each device runs its own members, either ``vmap(member_fn)``
  (``layout="vmap"``) or ``lax.map`` of the un-vmapped ``member_fn``
  (``layout="map"``; the default on several CPU host devices). With one CPU
  this is a plain vmap; with ``XLA_FLAGS=--xla_force_host_platform_device_count=K``
  it uses K host devices; on a GPU machine, the GPU; after
  :func:`jax.distributed.initialize` each process computes the members that
  sit on its own devices,
- written atomically to ``out_dir/chunk_XXXXX.npz`` (by process 0) once
  finished, together with the indices of the members it holds.

A sweep is identified by its parameters and metadata only (not by its
chunking): re-running it on the same folder, with any ``chunk_size``, loads
every finished member and computes only the missing ones. A chunk file that
cannot be read, or that belongs to another sweep, is ignored (left in place)
and its members are recomputed. A folder that holds a *different* sweep is
refused rather than overwritten.

No scheduler of our own: the processes of a multi-host sweep are started by
whatever launches jobs (a shell loop, SLURM, ...), each with
``jax.distributed.initialize``; they run the same program (SPMD).
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils

from . import _execute, _store
from ._execute import LAYOUTS, default_chunk_size, default_layout, shared_chunk_size
from ._store import tree_digest

__all__ = ["grid", "sweep", "SweepResult", "Chunk", "batch_size", "members", "default_layout",
           "default_chunk_size", "shared_chunk_size", "tree_digest", "LAYOUTS"]


def grid(**axes) -> dict[str, np.ndarray]:
    """Cartesian product of 1-D axes, flattened: ``grid(kp=[1, 2], kd=[3, 4, 5])``
    gives ``{"kp": (6,), "kd": (6,)}`` in row-major order (last axis fastest)."""
    if not axes:
        raise ValueError("grid needs at least one axis, e.g. grid(kp=[1, 2])")
    values = {}
    for name, v in axes.items():
        a = np.asarray(v, dtype=float)
        if a.ndim != 1 or a.size == 0:
            raise ValueError(f"grid axis {name!r} must be a non-empty 1-D sequence, got shape {a.shape}")
        values[name] = a
    mesh = np.meshgrid(*values.values(), indexing="ij")
    return {name: m.reshape(-1) for name, m in zip(values, mesh)}


def batch_size(params: Mapping[str, Any]) -> int:
    """Number of members of a batch of parameters (leading axis, same for all)."""
    sizes = {k: np.shape(v)[0] if np.ndim(v) else None for k, v in params.items()}
    lead = set(sizes.values())
    if None in lead or len(lead) != 1:
        raise ValueError(
            "params must map names to arrays that share one leading batch axis, "
            f"got leading sizes {sizes}")
    (n,) = lead
    if n < 1:
        raise ValueError("params must hold at least one member, got an empty batch")
    return int(n)


class SweepResult(dict):
    """Results per member (``dict`` name -> array with leading batch axis), plus
    ``info``: chunks and members computed and loaded, layout, chunk size,
    devices, processes and wall time."""

    info: dict


class Chunk(dict):
    """One finished chunk as handed to ``on_chunk``: ``dict`` name -> array with a
    leading axis over the chunk's members, and ``members``, their indices in the
    sweep."""

    members: np.ndarray


def sweep(
    member_fn: Callable[[dict], dict],
    params: Mapping[str, Any],
    *,
    out_dir: str | None = None,
    chunk_size: int | None = None,
    metadata: Mapping[str, Any] | None = None,
    progress: bool = True,
    on_chunk: Callable[[int, Chunk], None] | None = None,
    layout: str = "auto",
    devices: Sequence[Any] | None = None,
) -> SweepResult:
    r"""Evaluate ``member_fn`` on every member of ``params``, sharded over the devices.

    **Arguments:**

    - ``member_fn``: pure JAX function of one member's parameters (a dict of
      scalars/arrays, no batch axis) returning a dict of arrays. It must not
      raise on a bad member (use diffrax ``throw=False`` and return a status).
    - ``params``: dict name -> array with a leading batch axis (e.g. :func:`grid`).
    - ``out_dir``: folder for finished chunks and ``sweep.json`` metadata; the
      sweep resumes from it, member by member. ``None``: nothing is written.
    - ``chunk_size``: members per chunk (default :func:`default_chunk_size`:
      4 per device). Not part of the sweep's identity: a re-run with another
      chunk size reuses every finished member.
    - ``metadata``: JSON-able description (arm, controller, horizon, ...) saved
      with the chunks; with the parameters, it identifies the sweep.
    - ``progress``: tqdm bar over members. ``on_chunk(i, chunk)``: called after
      chunk number ``i`` is finished and saved; ``chunk`` is a :class:`Chunk`
      (results of its members, and ``chunk.members``, their indices).
    - ``layout``: ``"vmap"``: one ``jit(vmap(member_fn))`` per chunk; ``"map"``:
      per device, ``lax.map`` over its members of the un-vmapped
      ``member_fn`` in one kernel; ``"auto"``: :func:`default_layout`.
    - ``devices``: the devices to shard over (default ``jax.devices()``: all of
      them, in every process; a subset must be the same list in every process).

    **Returns:** a :class:`SweepResult` (dict of per-member arrays) whose
    ``info`` has ``computed_chunks``, ``loaded_chunks`` (chunk file numbers),
    ``computed_members``, ``loaded_members`` (member indices), ``ignored_files``
    (chunk files that could not be read or belong to another sweep),
    ``chunk_size``, ``layout``, ``devices``, ``processes``, ``wall_time``.
    """
    params = {k: np.asarray(v) for k, v in params.items()}
    n = batch_size(params)
    devices = list(jax.devices() if devices is None else devices)
    if not devices or len(set(devices)) != len(devices):
        raise ValueError(f"devices must be a non-empty list of distinct devices, got {devices}")
    chunk_size = default_chunk_size(devices) if chunk_size is None else int(chunk_size)
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size}")
    layout = _execute.check_layout(layout, devices)
    metadata = dict(metadata or {})
    lead = jax.process_index() == 0
    t0 = time.perf_counter()

    source, loaded, nxt, ignored = np.full(n, -1, np.int64), {}, 0, []
    if out_dir:
        fp = _store.prepare_dir(out_dir, params, metadata, n)
        if lead:
            source, loaded, nxt, ignored = _store.scan_dir(out_dir, fp, n)
            if ignored:
                warnings.warn(f"sweep: ignored unreadable or foreign chunk files in {out_dir!r}, "
                              f"their members are recomputed: {ignored}", stacklevel=2)
        # Process 0 decides which members are finished (and where they are) and
        # tells the others, so all processes run the same computations (a
        # mismatch would hang the collectives).
        if jax.process_count() > 1:
            decided = multihost_utils.broadcast_one_to_all(np.append(source, nxt))
            decided = np.asarray(decided).astype(np.int64)
            source, nxt = decided[:n], int(decided[n])
            wanted = sorted(set(source[source >= 0].tolist()) - set(loaded))
            loaded.update(_store.read_decided(out_dir, wanted, fp, n))

    results: dict[str, np.ndarray] = {}

    def store(idx, res):
        for k, v in res.items():
            v = np.asarray(v)
            if k not in results:
                results[k] = np.zeros((n,) + v.shape[1:], v.dtype)
            results[k][idx] = v

    loaded_chunks = sorted(set(source[source >= 0].tolist()))
    for number in loaded_chunks:
        idx, res = loaded[number]
        take = source[idx] == number
        store(idx[take], {k: v[take] for k, v in res.items()})
    finished = np.flatnonzero(source >= 0)
    missing = np.flatnonzero(source < 0)
    todo = [missing[s:s + chunk_size] for s in range(0, missing.size, chunk_size)]

    bar = None
    if progress and lead:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, initial=finished.size, desc="sweep", unit="member")
    computed_chunks = []
    if todo:
        fn, sharding = _execute.compiled_batch(member_fn, layout, tuple(devices))
        # Every chunk is padded to the same size (a multiple of the device
        # count): one compilation for the whole sweep.
        padded = -(-min(chunk_size, missing.size) // len(devices)) * len(devices)
    try:
        for j, idx in enumerate(todo):
            number = nxt + j
            res = _execute.run_chunk(fn, sharding, {k: v[idx] for k, v in params.items()},
                                     padded)
            if results and set(res) != set(results):
                raise ValueError(
                    f"member_fn returns {sorted(res)} but the finished members in {out_dir!r} "
                    f"hold {sorted(results)}: describe what changed in the metadata (a new sweep)")
            store(idx, res)
            computed_chunks.append(number)
            if out_dir and lead:
                _store.write_chunk(out_dir, number, res, idx, fp)
            if bar is not None:
                bar.update(idx.size)
            if on_chunk is not None:
                chunk = Chunk(res)
                chunk.members = idx
                on_chunk(number, chunk)
    finally:
        if bar is not None:
            bar.close()

    out = SweepResult(results)
    out.info = {
        "computed_chunks": computed_chunks,
        "loaded_chunks": loaded_chunks,
        "computed_members": missing.tolist(),
        "loaded_members": finished.tolist(),
        "ignored_files": ignored,
        "chunk_size": chunk_size,
        "layout": layout,
        "devices": [str(d) for d in devices],
        "processes": jax.process_count(),
        "wall_time": time.perf_counter() - t0,
    }
    return out


def members(params: Mapping[str, Any]):
    """Iterate over the members of a batch as dicts of scalars/arrays (for loops/tests)."""
    n = batch_size(params)
    for i in range(n):
        yield {k: np.asarray(v)[i] for k, v in params.items()}
