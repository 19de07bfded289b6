"""Baselines for phase estimation: an adaptive-frequency Hopf oscillator (online) and the Hilbert
transform (offline).

- :class:`AdaptiveHopf`, :func:`adaptive_hopf_init`, :func:`adaptive_hopf_update`: the adaptive
  frequency oscillator of Righetti, Buchli & Ijspeert (2006, Physica D 216:269-281), driven
  directly by one normalised sensor signal, as Heliot & Espiau's remark on injecting sensor
  signals into a Hopf oscillator suggests; one sample per update, jittable and vmappable.
- :func:`hilbert_phase`: the phase of the analytic signal, the offline reference the paper's
  introduction sets aside for online use.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike

from ..oscillators import HopfParams, hopf
from ..simulate import rk4_step
from .fusion import _GAIT_OMEGA, _param, _wrap_2pi

__all__ = ["AdaptiveHopf", "adaptive_hopf_init", "adaptive_hopf_phases", "adaptive_hopf_update", "hilbert_phase"]


class AdaptiveHopf(eqx.Module):
    """Adaptive-frequency Hopf oscillator, Righetti, Buchli & Ijspeert (2006):

    ``x' = gamma (mu - r^2) x - omega y + eps F(t)``, ``y' = gamma (mu - r^2) y + omega x``,
    ``omega' = -eps F(t) y / r``,

    driven by a sensor signal ``F`` normalised to zero mean and unit standard deviation (from
    training). Driven by a periodic ``F`` the oscillator's ``omega`` converges to a frequency
    component of ``F`` (their "dynamic Hebbian learning"), and its phase ``atan2(y, x)`` locks to it.

    Defaults, for gait: ``omega0 = 2 pi / 1.1`` rad/s (a 1.1 s stride); ``mu = 1`` (radius 1, the
    scale of a unit-std signal); ``gamma = 10``: the radius relaxes at ``2 gamma mu = 20`` /s, fast
    against the stride; ``eps = 1``: a cadence 30 % off ``omega0`` is learnt to within 2 % in about
    10 s of a unit-std sinusoidal drive (20 s at amplitude 1), ``omega`` then rippling by about 2 %
    at twice the drive's frequency (a larger ``eps`` learns faster and ripples more).

    Each sample interval is integrated with ``substeps`` RK4 steps, the signal held at the
    sample's value (so the drive leads by half a sample, ``omega dt / 2`` of phase); stability and
    accuracy need ``dt / substeps`` well below ``2.78 / (2 gamma mu)`` and ``1 / omega``.
    """

    gamma: Array
    mu: Array
    eps: Array
    omega0: Array
    substeps: int = eqx.field(static=True)

    def __init__(self, *, gamma=10.0, mu=1.0, eps=1.0, omega0=_GAIT_OMEGA, substeps: int = 2):
        self.gamma = _param("AdaptiveHopf", "gamma", gamma)
        self.mu = _param("AdaptiveHopf", "mu", mu)
        self.eps = _param("AdaptiveHopf", "eps", eps)
        self.omega0 = _param("AdaptiveHopf", "omega0", omega0)
        if not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"AdaptiveHopf: substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = int(substeps)


def adaptive_hopf_init(params: AdaptiveHopf, phase0: ArrayLike = 0.0) -> Array:
    """The state ``(x, y, omega)`` on the cycle (radius ``sqrt(mu)``) at phase ``phase0`` (rad),
    with ``omega = omega0``."""
    phase0 = jnp.asarray(phase0, jnp.result_type(phase0, float))
    radius = jnp.sqrt(jnp.asarray(params.mu, phase0.dtype))
    return jnp.stack([radius * jnp.cos(phase0), radius * jnp.sin(phase0), jnp.asarray(params.omega0, phase0.dtype)])


def _adaptive_field(t, state, args):
    gamma, mu, eps, drive = args
    xy, omega = state[:2], state[2]
    r2 = jnp.sum(xy**2)
    r = jnp.sqrt(jnp.where(r2 > 0, r2, 1))  # y / r is 0 at the origin, not NaN
    dxy = hopf(t, xy, HopfParams(gamma, mu, omega), jnp.stack([eps * drive, jnp.zeros_like(drive)]))
    return jnp.concatenate([dxy, (-eps * drive * xy[1] / r)[None]])


def adaptive_hopf_update(params: AdaptiveHopf, state: Array, dt: ArrayLike, signal: ArrayLike) -> tuple[Array, Array]:
    """One sample: integrate the oscillator over ``dt`` seconds driven by the (normalised) sample
    ``signal`` (``F = 0`` where it is NaN); return ``(state, phi)`` with ``phi = atan2(y, x)`` in
    ``[0, 2 pi)``."""
    dtype = state.dtype
    signal = jnp.asarray(signal, dtype)
    drive = jnp.where(jnp.isfinite(signal), signal, 0)
    args = tuple(jnp.asarray(p, dtype) for p in (params.gamma, params.mu, params.eps)) + (drive,)
    h = jnp.asarray(dt, dtype) / params.substeps
    state = lax.fori_loop(0, params.substeps, lambda _, y: rk4_step(_adaptive_field, 0.0, y, h, args), state)
    return state, _wrap_2pi(jnp.arctan2(state[1], state[0]))


@eqx.filter_jit
def adaptive_hopf_phases(params: AdaptiveHopf, t: ArrayLike, signals: ArrayLike) -> Array:
    """The oscillator run over a recording, one per column of ``signals`` (``(T, S)``, normalised,
    NaN where missing) at times ``t`` (``(T,)`` s), each started on its cycle at phase 0: the
    phases ``(T, S)`` (rad, ``[0, 2 pi)``) of :func:`adaptive_hopf_update` sample by sample."""
    t = jnp.asarray(t)
    dt = jnp.diff(t, prepend=t[:1])

    def lane(signal):
        def step(state, inputs):
            return adaptive_hopf_update(params, state, *inputs)

        return lax.scan(step, adaptive_hopf_init(params), (dt, signal))[1]

    return jax.vmap(lane, in_axes=1, out_axes=1)(jnp.asarray(signals))


def hilbert_phase(signal: ArrayLike) -> np.ndarray:
    """Phase (rad, ``[0, 2 pi)``) of the analytic signal of ``signal`` ``(N,)`` with its mean
    removed: ``x + i H[x]`` by FFT, the spectrum's negative frequencies zeroed and its positive
    ones doubled (as ``scipy.signal.hilbert``). NaN samples are linearly interpolated first (held
    at the ends). Offline only: every output depends on the whole record, and the ends suffer from
    the FFT's periodic wrap-around."""
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"hilbert_phase: signal must be 1-D with at least 2 samples, got shape {x.shape}")
    finite = np.isfinite(x)
    if not finite.any():
        raise ValueError("hilbert_phase: signal is all NaN")
    index = np.arange(x.size)
    x = np.interp(index, index[finite], x[finite])
    n = x.size
    gain = np.zeros(n)
    gain[0] = 1
    gain[1 : (n + 1) // 2] = 2
    if n % 2 == 0:
        gain[n // 2] = 1
    analytic = np.fft.ifft(np.fft.fft(x - x.mean()) * gain)
    phase = np.mod(np.angle(analytic), 2 * np.pi)
    return np.where(phase >= 2 * np.pi, 0.0, phase)
