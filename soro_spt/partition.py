r"""The fast/slow split of the pieces (docs/controllers.md, "Derivation").

The user names the fast pieces ``F`` and the slow pieces ``S`` (disjoint, both
non-empty, together all pieces; default: the first ``n_f`` proximal pieces are
fast). Index sets pick the 6-blocks of ``q``. With

    M = [[H_f, H_fs], [H_sf, H_s]],
    M^c = [[H_f, 0], [0, 0]],   M^p = [[0, H_fs], [H_sf, H_s]],

the singular-perturbation ratio is ``eps = ||M^p||_F / ||M^c||_F``.

The partition is pure topology: all of it is static (Python tuples), so it
never becomes a traced value and changing it recompiles.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Partition", "Blocks", "blocks", "split", "merge", "perturbation_ratio"]


def _pieces(name, value):
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"Partition.{name} must be a sequence of piece indices, "
                         f"got {value!r}") from None
    out = []
    for p in items:
        if isinstance(p, bool) or not isinstance(p, (int, np.integer)):
            raise ValueError(f"Partition.{name} must hold integer piece indices, got {p!r} "
                             f"in {items!r}")
        out.append(int(p))
    return tuple(sorted(out))


class Partition(eqx.Module):
    """Which pieces are fast (``fast``) and which slow (``slow``); 0-based, static.

    **Arguments:**

    - ``num_pieces``: the arm's number of pieces ``N``.
    - ``fast``, ``slow``: piece indices in ``0..N-1``; disjoint, both non-empty,
      together all pieces (stored sorted).
    """

    num_pieces: int = eqx.field(static=True)
    fast: tuple[int, ...] = eqx.field(static=True)
    slow: tuple[int, ...] = eqx.field(static=True)

    def __init__(self, num_pieces: int, fast, slow):
        if (isinstance(num_pieces, bool) or not isinstance(num_pieces, (int, np.integer))
                or num_pieces < 2):
            raise ValueError(f"Partition.num_pieces must be an integer >= 2 (one fast and "
                             f"one slow piece at least), got {num_pieces!r}")
        self.num_pieces = int(num_pieces)
        self.fast = _pieces("fast", fast)
        self.slow = _pieces("slow", slow)

    def __check_init__(self):
        n = self.num_pieces
        for name in ("fast", "slow"):
            idx = getattr(self, name)
            if not idx:
                raise ValueError(f"Partition.{name} must name at least one piece, got ()")
            if len(set(idx)) != len(idx):
                dup = sorted({p for p in idx if idx.count(p) > 1})
                raise ValueError(f"Partition.{name} names pieces {dup} more than once")
            bad = [p for p in idx if not 0 <= p < n]
            if bad:
                raise ValueError(f"Partition.{name} pieces must lie in 0..{n - 1} for a "
                                 f"{n}-piece arm, got {bad}")
        both = sorted(set(self.fast) & set(self.slow))
        if both:
            raise ValueError(f"Partition: pieces {both} are both fast and slow; the fast "
                             f"and slow sets must be disjoint")
        missing = sorted(set(range(n)) - set(self.fast) - set(self.slow))
        if missing:
            raise ValueError(f"Partition: pieces {missing} are neither fast nor slow; the "
                             f"fast and slow sets must cover all {n} pieces")

    @classmethod
    def proximal(cls, num_pieces: int, num_fast: int) -> "Partition":
        """The first ``num_fast`` (proximal, base-side) pieces fast, the rest slow."""
        if isinstance(num_fast, bool) or not isinstance(num_fast, (int, np.integer)):
            raise ValueError(f"Partition.proximal: num_fast must be an integer, got {num_fast!r}")
        if not 1 <= num_fast < num_pieces:
            raise ValueError(f"Partition.proximal: num_fast must be in 1..{num_pieces - 1} "
                             f"(both sets non-empty) for {num_pieces} pieces, got {num_fast}")
        return cls(num_pieces, range(num_fast), range(num_fast, num_pieces))

    @property
    def num_fast(self) -> int:
        return len(self.fast)

    @property
    def num_slow(self) -> int:
        return len(self.slow)

    @property
    def dof(self) -> int:
        return 6 * self.num_pieces

    @property
    def fast_dof(self) -> int:
        return 6 * self.num_fast

    @property
    def slow_dof(self) -> int:
        return 6 * self.num_slow

    @property
    def fast_index(self) -> np.ndarray:
        """Entries of ``q`` belonging to fast pieces, ``(6 n_f,)`` static ints."""
        return (6 * np.asarray(self.fast)[:, None] + np.arange(6)).reshape(-1)

    @property
    def slow_index(self) -> np.ndarray:
        """Entries of ``q`` belonging to slow pieces, ``(6 n_s,)`` static ints."""
        return (6 * np.asarray(self.slow)[:, None] + np.arange(6)).reshape(-1)

    def check_arm(self, arm) -> None:
        """``ValueError`` unless the partition has as many pieces as ``arm``."""
        if arm.num_pieces != self.num_pieces:
            raise ValueError(f"Partition has {self.num_pieces} pieces but the arm has "
                             f"{arm.num_pieces}")


class Blocks(NamedTuple):
    """``M = [[H_f, H_fs], [H_sf, H_s]]`` in the partition's (fast, slow) order."""

    H_f: jax.Array
    H_fs: jax.Array
    H_sf: jax.Array
    H_s: jax.Array


def _check_vector(partition: Partition, x, name):
    if jnp.shape(x)[-1:] != (partition.dof,):
        raise ValueError(f"{name} must have last dimension {partition.dof} = 6 x num_pieces, "
                         f"got shape {jnp.shape(x)}")


def blocks(partition: Partition, M) -> Blocks:
    """The four blocks of the ``(6N, 6N)`` matrix ``M``."""
    M = jnp.asarray(M)
    if M.shape != (partition.dof, partition.dof):
        raise ValueError(f"M must have shape ({partition.dof}, {partition.dof}), got {M.shape}")
    f, s = partition.fast_index, partition.slow_index
    return Blocks(H_f=M[np.ix_(f, f)], H_fs=M[np.ix_(f, s)], H_sf=M[np.ix_(s, f)],
                  H_s=M[np.ix_(s, s)])


def split(partition: Partition, x) -> tuple[jax.Array, jax.Array]:
    """``x[..., 6N] -> (x_f[..., 6 n_f], x_s[..., 6 n_s])``."""
    x = jnp.asarray(x)
    _check_vector(partition, x, "x")
    return x[..., partition.fast_index], x[..., partition.slow_index]


def merge(partition: Partition, x_f, x_s) -> jax.Array:
    """Inverse of :func:`split`: ``(x_f, x_s) -> x[..., 6N]``."""
    x_f, x_s = jnp.asarray(x_f), jnp.asarray(x_s)
    if x_f.shape[-1:] != (partition.fast_dof,) or x_s.shape[-1:] != (partition.slow_dof,):
        raise ValueError(f"merge: x_f and x_s must have last dimensions {partition.fast_dof} and "
                         f"{partition.slow_dof}, got shapes {x_f.shape} and {x_s.shape}")
    batch = jnp.broadcast_shapes(x_f.shape[:-1], x_s.shape[:-1])
    out = jnp.zeros(batch + (partition.dof,), jnp.result_type(x_f, x_s))
    out = out.at[..., partition.fast_index].set(jnp.broadcast_to(x_f, batch + x_f.shape[-1:]))
    return out.at[..., partition.slow_index].set(jnp.broadcast_to(x_s, batch + x_s.shape[-1:]))


def perturbation_ratio(partition: Partition, M) -> jax.Array:
    r"""``eps = ||M^p||_F / ||M^c||_F = sqrt(||M||_F^2 - ||H_f||_F^2) / ||H_f||_F``."""
    b = blocks(partition, M)
    core = jnp.sum(b.H_f**2)
    pert = jnp.sum(b.H_fs**2) + jnp.sum(b.H_sf**2) + jnp.sum(b.H_s**2)
    return jnp.sqrt(pert / core)
