r"""The sampled loop under white measurement noise: its stationary error covariance and
the noise floor it predicts.

Linearised at its fixed point (:func:`~soro_spt.analysis.period_map` with
``noise_inputs=True``), one slow period of the loop maps a deviation ``x`` of its state
(``q``, ``qd``, the held values, the delay line) and the measurement noise ``w_j`` at its
``m`` fast samples to

    x+ = A x + G w,      w ~ N(0, W),  W = I_m (x) diag(q_std^2, qd_std^2)

(the noise of :class:`soro_spt.Noise`: independent at every sample and strain). If the
spectral radius of ``A`` is below 1 the deviation's covariance at the slow instants
converges to the solution of the discrete Lyapunov equation

    P = A P A^T + G W G^T

(:func:`discrete_lyapunov`). Its ``q`` block is the covariance of the strain error
``q - q^d`` at the slow instants, where a run's ``final_error`` is measured (its
horizon is a whole number of slow periods). The predicted floor
(:class:`NoiseFloor`) is given as each strain's RMS error, their RMS, and the mean
and 95th percentile of ``max_i |q_i - q^d_i|``, the experiments' ``final_error``
(:func:`soro_spt.measures.final_error`), by sampling the Gaussian.
"""

from __future__ import annotations

import typing

import numpy as np

from ..control.reader import check_noise_levels
from .linearise import PeriodMap, period_map, spectral_radius

__all__ = ["discrete_lyapunov", "stationary_covariance", "NoiseFloor", "noise_floor",
           "floor_of"]


def discrete_lyapunov(A, Q, *, method: str = "doubling", tolerance: float = 1e-13,
                      max_iterations: int = 200) -> np.ndarray:
    r"""The solution ``P`` of ``P = A P A^T + Q`` (float64 NumPy).

    **Arguments:** ``A``: square, spectral radius < 1; ``Q``: symmetric, the same size.
    ``method``: ``"doubling"`` (``P <- P + A_k P A_k^T``, ``A_k <- A_k^2``: after ``k``
    steps the sum of ``2^k`` terms of ``sum_j A^j Q A^jT``; for any size) or
    ``"kronecker"`` (``(I - A (x) A) vec P = vec Q``, one dense solve of size ``N^2``: a
    check for small ``N``). ``tolerance``: the doubling stops when a step changes ``P``
    by less than this, relative; ``max_iterations``: at most so many steps.

    **Returns:** ``P`` (symmetric). ``ValueError`` if ``A`` is not stable (nothing is
    stationary) or the iteration did not converge.
    """
    A, Q = np.asarray(A, float), np.asarray(Q, float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or Q.shape != A.shape:
        raise ValueError(f"discrete_lyapunov: A and Q must be square and of one shape, got "
                         f"{A.shape} and {Q.shape}")
    if method not in ("doubling", "kronecker"):
        raise ValueError(f"discrete_lyapunov: method must be 'doubling' or 'kronecker', got "
                         f"{method!r}")
    rho = spectral_radius(A)[0]
    if not rho < 1:
        raise ValueError(f"discrete_lyapunov: A must be stable (spectral radius < 1) for a "
                         f"stationary covariance, got spectral radius {rho:.6g}")
    if method == "kronecker":
        N = A.shape[0]
        P = np.linalg.solve(np.eye(N * N) - np.kron(A, A), Q.reshape(-1)).reshape(N, N)
        return 0.5 * (P + P.T)
    P, Ak = 0.5 * (Q + Q.T), A.copy()
    for _ in range(max_iterations):
        dP = Ak @ P @ Ak.T
        P = P + dP
        Ak = Ak @ Ak
        if np.abs(dP).max() <= tolerance * max(np.abs(P).max(), 1e-300):
            return 0.5 * (P + P.T)
    raise ValueError(f"discrete_lyapunov: the doubling did not converge in {max_iterations} "
                     f"steps (spectral radius {rho:.12g})")


def stationary_covariance(pm: PeriodMap, q_std, qd_std) -> np.ndarray:
    """The stationary covariance of the state deviation of :class:`PeriodMap` ``pm`` (built
    with ``noise_inputs=True``) at the slow instants, under white measurement noise of
    standard deviations ``q_std``, ``qd_std`` (scalars or ``(6N,)``, >= 0) at every fast
    sample. ``(len(z), len(z))``."""
    if pm.noise_jacobian is None:
        raise ValueError("stationary_covariance: the period map has no noise Jacobian; build "
                         "it with period_map(..., noise_inputs=True)")
    n = pm.n
    s_q, s_qd = (np.asarray(x) for x in check_noise_levels(
        "stationary_covariance", n, q_std=q_std, qd_std=qd_std))
    G = np.asarray(pm.noise_jacobian)
    m = G.shape[1] // (2 * n)
    w = np.tile(np.concatenate([s_q, s_qd]) ** 2, m)
    return discrete_lyapunov(pm.jacobian, (G * w) @ G.T)


class NoiseFloor(typing.NamedTuple):
    """What the linearised loop predicts under white measurement noise (module docstring).

    ``covariance``: ``(6N, 6N)``, of ``q - q^d`` at the slow instants; ``strain_rms``:
    ``(6N,)``, its diagonal's square root; ``rms``: the RMS over the strains
    (``sqrt(trace / 6N)``); ``final_error``: the mean of ``max_i |q_i - q^d_i|`` (the
    experiments' final error) and ``final_error_95``: its 95th percentile;
    ``spectral_radius``: of the period map; ``period_map``: the map itself.
    """

    covariance: np.ndarray
    strain_rms: np.ndarray
    rms: float
    final_error: float
    final_error_95: float
    spectral_radius: float
    period_map: PeriodMap


def floor_of(pm: PeriodMap, q_std, qd_std, *, samples: int = 20000, seed: int = 0) -> NoiseFloor:
    """:class:`NoiseFloor` of a period map built with ``noise_inputs=True``: the Lyapunov
    equation solved (:func:`stationary_covariance`) and the distribution of
    ``max_i |e_i|`` sampled (``samples`` Gaussian draws from ``seed``)."""
    if not (isinstance(samples, int) and samples >= 100):
        raise ValueError(f"floor_of: samples must be an integer >= 100, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"floor_of: seed must be an integer, got {seed!r}")
    n = pm.n
    P = stationary_covariance(pm, q_std, qd_std)[:n, :n]
    lam, V = np.linalg.eigh(0.5 * (P + P.T))
    root = V * np.sqrt(np.clip(lam, 0.0, None))
    e = np.random.default_rng(int(seed)).standard_normal((samples, n)) @ root.T
    peak = np.abs(e).max(1)
    return NoiseFloor(covariance=P, strain_rms=np.sqrt(np.clip(np.diag(P), 0.0, None)),
                      rms=float(np.sqrt(max(np.trace(P), 0.0) / n)),
                      final_error=float(peak.mean()),
                      final_error_95=float(np.quantile(peak, 0.95)),
                      spectral_radius=pm.spectral_radius, period_map=pm)


def noise_floor(arm, controller, reference, *, q_std, qd_std, h_fast: float,
                slow_every: int = 1, delay: float = 0.0, samples: int = 20000, seed: int = 0,
                **settings) -> NoiseFloor:
    """The noise floor of a sampled loop at its target (module docstring).

    **Arguments:** ``arm``, ``controller``, ``reference`` (a set point), ``h_fast``,
    ``slow_every``, ``delay``: as :func:`~soro_spt.analysis.period_map`, and its other
    keywords in ``settings`` (``hold``, ``model``, ...); ``q_std``, ``qd_std``: the
    measurement noise's standard deviations (as :class:`soro_spt.Noise` takes them:
    scalars or ``(6N,)``, finite, >= 0); ``samples``, ``seed``: the sampling of
    ``max_i |e_i|``.

    **Returns:** a :class:`NoiseFloor`. ``ValueError`` for bad input (before anything
    compiles) and when the linearised loop is unstable (no floor: it diverges).
    """
    n = getattr(arm, "dof", None)
    if not isinstance(n, int):
        raise TypeError(f"noise_floor: arm must be a soro_spt.Arm, got {type(arm).__name__}")
    check_noise_levels("noise_floor", n, q_std=q_std, qd_std=qd_std)
    if not (isinstance(samples, int) and samples >= 100):
        raise ValueError(f"noise_floor: samples must be an integer >= 100, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"noise_floor: seed must be an integer, got {seed!r}")
    pm = period_map(arm, controller, reference, h_fast=h_fast, slow_every=slow_every,
                    delay=delay, noise_inputs=True, **settings)
    return floor_of(pm, q_std, qd_std, samples=samples, seed=seed)
