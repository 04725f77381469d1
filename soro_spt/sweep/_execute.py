r"""How a chunk of members runs: the layout, the sharding over devices, the padding."""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["LAYOUTS", "default_layout", "default_chunk_size", "check_layout", "compiled_batch",
           "run_chunk"]

LAYOUTS = ("vmap", "map", "auto")
# Members per device in a default chunk: fine-grained progress and resume, and
# enough members per kernel call that dispatch and the chunk file cost nothing
# next to one closed-loop run.
MEMBERS_PER_DEVICE = 4


def local_cpu_devices(devices) -> int:
    """How many of ``devices`` are CPU devices of this process (0 if any is not a CPU)."""
    if not all(d.platform == "cpu" for d in devices):
        return 0
    return sum(d.process_index == jax.process_index() for d in devices)


def default_layout(devices=None) -> str:
    """The layout ``layout="auto"`` picks (measured, docs/sweeps.md): ``"map"`` on
    several CPU host devices of one process (where ``"vmap"`` can deadlock),
    ``"vmap"`` on one CPU device (where its batched kernels use the thread pool
    and it was the faster of the two) and on other platforms."""
    devices = jax.devices() if devices is None else devices
    return "map" if local_cpu_devices(devices) > 1 else "vmap"


def default_chunk_size(devices=None) -> int:
    """Members per chunk by default: a few members per device."""
    devices = jax.devices() if devices is None else devices
    return MEMBERS_PER_DEVICE * len(devices)


def shared_chunk_size(sizes, devices: int) -> int:
    """Members per chunk for several sweeps that share one compiled chunk shape: a
    multiple of ``devices`` (at most ``MEMBERS_PER_DEVICE`` per device) that pads the
    fewest members over sweeps of ``sizes`` members; ties go to the larger chunk."""
    if not (isinstance(devices, int) and devices >= 1):
        raise ValueError(f"devices must be an integer >= 1, got {devices!r}")
    if not sizes or any(not (isinstance(n, int) and n >= 1) for n in sizes):
        raise ValueError(f"sizes must be member counts >= 1, got {sizes!r}")
    best = None
    for c in range(devices, MEMBERS_PER_DEVICE * devices + 1, devices):
        padded = sum(-(-n // c) * c for n in sizes)
        if best is None or padded <= best[0]:
            best = (padded, c)
    return best[1]


def check_layout(layout, devices) -> str:
    """The layout to use (``"auto"`` resolved), warning where it can deadlock."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    layout = default_layout(devices) if layout == "auto" else layout
    if layout == "vmap" and local_cpu_devices(devices) > 1:
        warnings.warn(
            "sweep: layout='vmap' on several CPU host devices can deadlock: each device's "
            "program holds a thread of XLA's intra-op pool while a batched LAPACK call in "
            "it (e.g. a vmapped Cholesky) waits for work it queued on that same pool. Use "
            "layout='map' (the default there), or a pool with more threads than devices "
            "(NPROC=8 in the environment before JAX starts).", stacklevel=3)
    return layout


@functools.lru_cache(maxsize=32)
def compiled_batch(member_fn, layout, devices):
    # Cached: a new jit wrapper per call would recompile every sweep.
    mesh = Mesh(np.array(devices), ("batch",))
    spec = PartitionSpec("batch")
    sharding = NamedSharding(mesh, spec)
    # One program per device over the members on that device: ``vmap`` of
    # member_fn, or ``lax.map`` of the un-vmapped member_fn (a loop inside one
    # kernel). Per device, so that no collective joins the devices inside the
    # members' loops (a vmapped adaptive solver's "any member still running"
    # would otherwise be an all-reduce per step) and a device whose members
    # finish early does not wait for the others. No collectives inside, so no
    # varying-axes check (diffrax's loops mix device-varying and replicated
    # carries).
    body = jax.vmap(member_fn) if layout == "vmap" else (lambda p: jax.lax.map(member_fn, p))
    local = jax.shard_map(body, mesh=mesh, in_specs=(spec,), out_specs=spec, check_vma=False)
    fn = jax.jit(local, in_shardings=(sharding,), out_shardings=sharding)
    return fn, sharding


def run_chunk(fn, sharding, chunk_params, padded_m):
    m = len(next(iter(chunk_params.values())))
    padded = {k: np.concatenate([v, np.repeat(v[-1:], padded_m - m, 0)], 0)
              for k, v in chunk_params.items()}
    dtype = jnp.result_type(float)
    inputs = {
        k: jax.make_array_from_callback(v.shape, sharding, lambda idx, v=v: v[idx].astype(dtype))
        for k, v in padded.items()
    }
    out = fn(inputs)
    if jax.process_count() > 1:
        out = multihost_utils.process_allgather(out, tiled=True)
    return {k: np.asarray(v)[:m] for k, v in out.items()}
