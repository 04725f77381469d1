"""One warning when the library computes in float32.

JAX computes in float32 unless ``jax_enable_x64`` is switched on. The PCS dynamics
and the closed loops are written for float64 (tolerances of 1e-8 and below, stiff
elastic terms): in float32 the integrators take more steps or fail, and the
numbers differ from the documented ones. :func:`warn_if_float32` is called by
:func:`soro_spt.simulate` and :func:`soro_spt.forward_dynamics`; it warns once per
process (a module flag, so the check costs one attribute test afterwards).
"""

from __future__ import annotations

import warnings

import numpy as np

__all__ = ["warn_if_float32", "MESSAGE"]

MESSAGE = ("soro_spt is computing in float32 (jax_enable_x64 is off): results are float32 "
           "and tolerances below ~1e-6 cannot be met. Switch float64 on before any JAX "
           "computation: jax.config.update('jax_enable_x64', True), or set JAX_ENABLE_X64=1.")

_warned = False


def warn_if_float32(x, stacklevel: int = 3) -> None:
    """``UserWarning`` (once per process) if ``x`` (an array or tracer) is float32 or narrower."""
    global _warned
    if _warned:
        return
    dtype = getattr(x, "dtype", None)
    if dtype is None:
        return
    try:
        dtype = np.dtype(dtype)
    except TypeError:  # e.g. PRNG key dtypes
        return
    if dtype.kind == "f" and dtype.itemsize < 8:
        _warned = True
        warnings.warn(MESSAGE, UserWarning, stacklevel=stacklevel)
