"""Harmonic-balance design of oscillator networks, Pina Filho & Dutra sections 5-6.

Given target trajectories ``theta_i = theta_i0 + A_i cos(n_i omega t + alpha_i)`` (eqs. 6, 12-14,
20-22) and chosen eps_i, delta_i and couplings, the harmonic balance fixes p_i, q_i and Omega_i.

For an oscillator ``h`` at ``nu_h = n_h omega`` the first-harmonic balance of eq. (11) gives::

    C_h = sum_k c_velocity[h, k] (A_h - [n_k = n_h] A_k cos(alpha_h - alpha_k))
        + sum_j c_product[h, j] [2 n_j = n_h] (n_j / n_h) A_j^2 cos(alpha_h - 2 alpha_j) / 2
    Omega_h^2 = nu_h^2 - (nu_h / A_h) sum_k c_velocity[h, k] [n_k = n_h] A_k sin(alpha_h - alpha_k)
              + (omega / (2 A_h)) sum_j c_product[h, j] [2 n_j = n_h] n_j A_j^2 sin(alpha_h - 2 alpha_j)

and, with Hebisch's relation ``q_h = eps_h p_h / (delta_h nu_h^2)`` (eqs. 8, 25, 28, 31),
``p_h = ((eps_h + delta_h) A_h + C_h) / (eps_h A_h^3)``. A mixed edge ``c theta_j' x_k`` into ``h``
(:mod:`cpgjax.network`) adds ``s c n_j A_j A_k cos(d) / (2 n_h)`` to ``C_h`` and
``s c omega n_j A_j A_k sin(d) / (2 A_h)`` to ``Omega_h^2`` when its frequencies combine to
``n_h``: ``n_j + n_k = n_h`` (``d = alpha_h - alpha_j - alpha_k``, ``s = 1``), ``n_j - n_k = n_h``
(``d = alpha_h - alpha_j + alpha_k``, ``s = 1``) or ``n_k - n_j = n_h``
(``d = alpha_h - alpha_k + alpha_j``, ``s = -1``); with ``j = k`` this is the product term above.

With all ``n = 1`` these are eqs. (8)-(10); with ``n_h = 2``, ``n_i = 1`` eqs. (15)-(16); with the
paper's graph and ``alpha = 0`` eqs. (23)-(31) (:func:`paper_design`). A pure van der Pol
oscillator (``delta = 0``) gets ``p = 4 (eps A + C) / (eps A^3)``, a pure Rayleigh one
(``eps = 0``) ``q = 4 (delta A + C) / (3 delta nu^2 A^3)``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from .network import HybridNetwork, SwitchedNetwork, check_mixed

__all__ = [
    "Balance",
    "DesignSpec",
    "DesignStatus",
    "SwitchedSpec",
    "balance",
    "design",
    "paper_couplings",
    "paper_design",
    "retune",
    "target_trajectory",
]


class DesignStatus(enum.IntEnum):
    """Per-oscillator outcome of :func:`balance`: the first condition that fails."""

    OK = 0
    ZERO_AMPLITUDE = 1  # A_i = 0: the formulas divide by it
    NO_DAMPING = 2  # eps_i = delta_i = 0: the balance does not fix the amplitude
    NEGATIVE_OMEGA_SQUARED = 3  # Omega_i^2 < 0: no real Omega_i
    NEGATIVE_P = 4  # p_i < 0: no limit cycle of that amplitude (the paper needs p >= 0)
    NEGATIVE_Q = 5  # q_i < 0


_STATUS_TEXT = {
    DesignStatus.ZERO_AMPLITUDE: "amplitude A = {A} is zero (the harmonic balance divides by it)",
    DesignStatus.NO_DAMPING: "eps = {eps} and delta = {delta}: with no damping the balance does not fix p or q",
    DesignStatus.NEGATIVE_OMEGA_SQUARED: "Omega^2 = {Omega2:.6g} < 0: no real Omega",
    DesignStatus.NEGATIVE_P: "p = {p:.6g} < 0: no limit cycle of amplitude {A} (p >= 0 is required)",
    DesignStatus.NEGATIVE_Q: "q = {q:.6g} < 0: no limit cycle of amplitude {A} (q >= 0 is required)",
}


class DesignSpec(eqx.Module):
    """Target trajectories and chosen parameters of a network design.

    The targets are ``theta_i = offset_i + amplitude_i cos(ratio_i omega t + phase_i)`` with
    ``phase`` in radians, ``omega`` in rad/s and angles in ``unit``. ``eps``, ``delta`` and the
    coupling matrices are chosen by the designer; :func:`design` returns p, q and Omega.
    """

    amplitude: Array
    phase: Array
    offset: Array
    eps: Array
    delta: Array
    c_velocity: Array
    c_product: Array
    c_mixed: Array
    omega: Array
    ratio: tuple[int, ...] = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    unit: str = eqx.field(static=True, default="deg")
    mixed: tuple[tuple[int, int, int], ...] = eqx.field(static=True, default=())

    def __init__(
        self,
        *,
        amplitude: ArrayLike,
        offset: ArrayLike,
        eps: ArrayLike,
        delta: ArrayLike,
        ratio: tuple[int, ...],
        omega: ArrayLike = 1.0,
        phase: ArrayLike | None = None,
        c_velocity: ArrayLike | None = None,
        c_product: ArrayLike | None = None,
        mixed: tuple[tuple[int, int, int], ...] = (),
        c_mixed: ArrayLike | None = None,
        names: tuple[str, ...] | None = None,
        unit: str = "deg",
    ):
        ratio = tuple(int(r) for r in ratio)
        n = len(ratio)
        if n == 0 or any(r < 1 for r in ratio):
            raise ValueError(f"DesignSpec: ratio must be positive integers, got {ratio}")
        arrays = {"amplitude": amplitude, "offset": offset, "eps": eps, "delta": delta}
        arrays["phase"] = jnp.zeros(n) if phase is None else phase
        for key, value in arrays.items():
            value = jnp.asarray(value, dtype=float)
            if value.shape[-1:] != (n,):
                raise ValueError(f"DesignSpec: {key} has shape {value.shape}, expected (..., {n})")
            arrays[key] = value
        for key, value in {"c_velocity": c_velocity, "c_product": c_product}.items():
            value = jnp.zeros((n, n)) if value is None else jnp.asarray(value, dtype=float)
            if value.shape[-2:] != (n, n):
                raise ValueError(f"DesignSpec: {key} has shape {value.shape}, expected (..., {n}, {n})")
            arrays[key] = value
        self.mixed = check_mixed(mixed, n, "DesignSpec")
        lead = arrays["amplitude"].shape[:-1]
        c_mixed = jnp.zeros(lead + (len(self.mixed),)) if c_mixed is None else jnp.asarray(c_mixed, dtype=float)
        if c_mixed.shape[-1:] != (len(self.mixed),):
            raise ValueError(f"DesignSpec: c_mixed has shape {c_mixed.shape}, expected (..., {len(self.mixed)})")
        arrays["c_mixed"] = c_mixed
        for key in ("eps", "delta"):
            if not isinstance(arrays[key], jax.core.Tracer) and np.any(np.asarray(arrays[key]) < 0):
                raise ValueError(f"DesignSpec: {key} must be >= 0, got {arrays[key]}")
        self.names = tuple(f"x{i}" for i in range(n)) if names is None else tuple(names)
        if len(self.names) != n:
            raise ValueError(f"DesignSpec: {len(self.names)} names for {n} oscillators")
        for key, value in arrays.items():
            setattr(self, key, value)
        self.omega = jnp.asarray(omega, dtype=float)
        self.ratio = ratio
        self.unit = unit


class SwitchedSpec(eqx.Module):
    """Two designs of one network, switched by the sign of a scheduling signal.

    See :class:`cpgjax.network.SwitchedNetwork` for the meaning of the fields.
    """

    negative: DesignSpec
    positive: DesignSpec
    signal_index: int = eqx.field(static=True)
    signal: str = eqx.field(static=True, default="velocity")


class Balance(eqx.Module):
    """Result of :func:`balance`: p, q, Omega and a per-oscillator :class:`DesignStatus` code."""

    p: Array
    q: Array
    Omega: Array
    Omega_squared: Array
    status: Array


def balance(spec: DesignSpec) -> Balance:
    """Solve the first-harmonic balance of eq. (11) for p, q and Omega (see the module docstring).

    Pure JAX: jits, vmaps and differentiates; a spec with a leading batch axis gives a batch.
    Failures come back as ``status`` codes per oscillator (:class:`DesignStatus`); their p, q and
    Omega hold NaN (``Omega_squared`` keeps its value).
    """
    raw = _balance_raw(spec)
    failed = raw.status != DesignStatus.OK
    return eqx.tree_at(
        lambda r: (r.p, r.q, r.Omega),
        raw,
        tuple(jnp.where(failed, jnp.nan, x) for x in (raw.p, raw.q, raw.Omega)),
    )


def _balance_raw(spec: DesignSpec) -> Balance:
    """:func:`balance` before failed entries are masked (error messages quote the values)."""
    if spec.amplitude.ndim > 1:  # a batch of specs
        return jax.vmap(_balance_raw)(spec)
    A, alpha = spec.amplitude, spec.phase
    eps, delta, omega = spec.eps, spec.delta, spec.omega
    ratio = np.asarray(spec.ratio, dtype=float)
    nu = ratio * omega
    same = (ratio[:, None] == ratio[None, :]).astype(float)  # [n_k = n_h]
    double = (ratio[:, None] == 2 * ratio[None, :]).astype(float)  # [2 n_j = n_h]
    safe_A = jnp.where(A == 0, 1.0, A)
    d_same = alpha[:, None] - alpha[None, :]
    d_double = alpha[:, None] - 2 * alpha[None, :]
    cv, cp = spec.c_velocity, spec.c_product
    Aj = A[None, :]
    coupling = jnp.sum(cv * (A[:, None] - same * Aj * jnp.cos(d_same)), -1)
    coupling += jnp.sum(cp * double * (ratio[None, :] / ratio[:, None]) * Aj**2 * jnp.cos(d_double), -1) / 2
    Omega2 = (
        nu**2
        - nu / safe_A * jnp.sum(cv * same * Aj * jnp.sin(d_same), -1)
        + omega / (2 * safe_A) * jnp.sum(cp * double * ratio[None, :] * Aj**2 * jnp.sin(d_double), -1)
    )
    for e, (h, j, k) in enumerate(spec.mixed):
        n_h, n_j, n_k = spec.ratio[h], spec.ratio[j], spec.ratio[k]
        if n_j + n_k == n_h:
            sign, d = 1.0, alpha[h] - alpha[j] - alpha[k]
        elif n_j - n_k == n_h:
            sign, d = 1.0, alpha[h] - alpha[j] + alpha[k]
        elif n_k - n_j == n_h:
            sign, d = -1.0, alpha[h] - alpha[k] + alpha[j]
        else:
            continue  # no component at the oscillator's own frequency
        pre = sign * spec.c_mixed[e] * n_j * A[j] * A[k] / 2
        coupling = coupling.at[h].add(pre * jnp.cos(d) / n_h)
        Omega2 = Omega2.at[h].add(omega * pre * jnp.sin(d) / safe_A[h])
    safe_eps = jnp.where(eps == 0, 1.0, eps)
    safe_delta = jnp.where(delta == 0, 1.0, delta)
    A3 = safe_A**3
    p_hybrid = ((eps + delta) * safe_A + coupling) / (safe_eps * A3)
    p_vdp = 4 * (eps * safe_A + coupling) / (safe_eps * A3)
    q_rayleigh = 4 * (delta * safe_A + coupling) / (3 * safe_delta * nu**2 * A3)
    p = jnp.where(delta == 0, p_vdp, jnp.where(eps == 0, 0.0, p_hybrid))
    q = jnp.where(eps == 0, q_rayleigh, jnp.where(delta == 0, 0.0, eps * p / (safe_delta * nu**2)))
    status = jnp.full(A.shape, DesignStatus.OK, dtype=jnp.int32)
    for code, bad in reversed(
        [
            (DesignStatus.ZERO_AMPLITUDE, A == 0),
            (DesignStatus.NO_DAMPING, (eps == 0) & (delta == 0)),
            (DesignStatus.NEGATIVE_OMEGA_SQUARED, Omega2 < 0),
            (DesignStatus.NEGATIVE_P, p < 0),
            (DesignStatus.NEGATIVE_Q, q < 0),
        ]
    ):
        status = jnp.where(bad, int(code), status)
    Omega = jnp.sqrt(jnp.maximum(Omega2, 0.0))
    return Balance(p=p, q=q, Omega=Omega, Omega_squared=Omega2, status=status)


def _raise_for_status(spec: DesignSpec, result: Balance, label: str) -> None:
    status = np.asarray(result.status)
    if not np.any(status):
        return
    index = tuple(int(i) for i in np.argwhere(status)[0])
    code = DesignStatus(int(status[index]))

    def at(x):
        return float(np.broadcast_to(np.asarray(x), status.shape)[index])

    values = {
        "A": at(spec.amplitude),
        "eps": at(spec.eps),
        "delta": at(spec.delta),
        "Omega2": at(result.Omega_squared),
        "p": at(result.p),
        "q": at(result.q),
    }
    where = f" (batch index {index[:-1]})" if len(index) > 1 else ""
    raise ValueError(
        f"design{label}: oscillator {spec.names[index[-1]]!r}{where} has no real harmonic-balance"
        " solution: " + _STATUS_TEXT[code].format(**values)
    )


def _network(spec: DesignSpec, result: Balance) -> HybridNetwork:
    return HybridNetwork(
        eps=spec.eps,
        p=result.p,
        delta=spec.delta,
        q=result.q,
        Omega=result.Omega,
        offset=spec.offset,
        c_velocity=spec.c_velocity,
        c_product=spec.c_product,
        mixed=spec.mixed,
        c_mixed=spec.c_mixed,
        names=spec.names,
        unit=spec.unit,
    )


def _design_one(spec: DesignSpec, label: str) -> HybridNetwork:
    result = _balance_raw(spec)
    if isinstance(result.status, jax.core.Tracer):
        p = eqx.error_if(
            result.p,
            result.status != DesignStatus.OK,
            "design: the harmonic balance has no real solution for some oscillator; "
            "call cpgjax.balance for per-oscillator status codes",
        )
        result = eqx.tree_at(lambda r: r.p, result, p)
    else:
        _raise_for_status(spec, result, label)
    return _network(spec, result)


def design(spec: DesignSpec | SwitchedSpec) -> HybridNetwork | SwitchedNetwork:
    """Parameters p, q, Omega that make the targets of ``spec`` a harmonic-balance solution.

    Raises ``ValueError`` naming the oscillator and the quantity when there is no real solution
    (zero amplitude, no damping, Omega^2 < 0, p < 0 or q < 0). Under ``jit`` or ``vmap`` the check
    becomes an :func:`equinox.error_if`; use :func:`balance` for per-lane status codes instead.
    """
    if isinstance(spec, SwitchedSpec):
        return SwitchedNetwork(
            negative=_design_one(spec.negative, " (negative half)"),
            positive=_design_one(spec.positive, " (positive half)"),
            signal_index=spec.signal_index,
            signal=spec.signal,
        )
    return _design_one(spec, "")


def _replace(spec: DesignSpec, omega, amplitudes, pick) -> DesignSpec:
    if omega is not None:
        omega = float(omega)
        if not omega > 0:
            raise ValueError(f"retune: omega must be > 0 rad/s, got {omega}")
        spec = eqx.tree_at(lambda s: s.omega, spec, jnp.asarray(omega))
    if amplitudes:
        amplitude = spec.amplitude
        for name, value in amplitudes.items():
            if name not in spec.names:
                raise ValueError(f"retune: no oscillator named {name!r}; the network has {spec.names}")
            amplitude = amplitude.at[..., spec.names.index(name)].set(pick(value))
        spec = eqx.tree_at(lambda s: s.amplitude, spec, amplitude)
    return spec


def retune(
    spec: DesignSpec | SwitchedSpec,
    *,
    omega: float | None = None,
    amplitudes: Mapping[str, float | tuple[float, float]] | None = None,
) -> HybridNetwork | SwitchedNetwork:
    """Design the network anew for a new gait frequency and/or new amplitudes (the paper's
    conclusion 3: frequency and step length).

    ``omega`` is the new fundamental frequency in rad/s; ``amplitudes`` maps oscillator names to
    new amplitudes (for a :class:`SwitchedSpec` a value for both halves or a pair
    ``(negative, positive)``). Everything else in ``spec`` stays as chosen.
    """
    if isinstance(spec, SwitchedSpec):
        halves = [
            _replace(half, omega, amplitudes, lambda v, i=i: v[i] if isinstance(v, tuple) else v)
            for i, half in enumerate((spec.negative, spec.positive))
        ]
        spec = SwitchedSpec(negative=halves[0], positive=halves[1], signal_index=spec.signal_index, signal=spec.signal)
    else:
        spec = _replace(spec, omega, amplitudes, lambda v: v)
    return design(spec)


def paper_couplings(
    *, c3_9: float, c9_3: float, c3_12: float, c12_3: float, c9_12: float, c12_9: float
) -> tuple[Array, Array]:
    """The coupling graph of eqs. (17)-(19) as ``(c_velocity, c_product)`` matrices, oscillator
    order theta3, theta9, theta12: the knees are velocity-coupled to each other (eq. 5), hip and
    knees product-coupled both ways (eq. 11)."""
    c_velocity = jnp.asarray([[0, 0, c3_12], [0, 0, 0], [c12_3, 0, 0]], dtype=float)
    c_product = jnp.asarray([[0, c3_9, 0], [c9_3, 0, c9_12], [0, c12_9, 0]], dtype=float)
    return c_velocity, c_product


def paper_design(
    *,
    A3: float,
    A9: float,
    A12: float,
    theta3o: float,
    theta9o: float,
    theta12o: float,
    eps: tuple[float, float, float],
    delta: tuple[float, float, float],
    c3_9: float,
    c9_3: float,
    c3_12: float,
    c12_3: float,
    c9_12: float,
    c12_9: float,
    omega: float = 1.0,
) -> HybridNetwork:
    """The closed forms of Pina Filho & Dutra eqs. (23)-(31) for the 3-oscillator CPG (eqs. 17-19)
    with ``alpha_3 = alpha_9 = alpha_12 = 0``. Oscillator order: theta3 (knee), theta9 (hip),
    theta12 (knee); angles in degrees, ``eps``/``delta`` in that order.

    Raises ``ValueError`` naming the oscillator and quantity where a formula divides by zero.
    """
    e3, e9, e12 = eps
    d3, d9, d12 = delta
    for name, quantity, value in [
        ("theta3", "A3", A3), ("theta9", "A9", A9), ("theta12", "A12", A12),
        ("theta3", "eps", e3), ("theta9", "eps", e9), ("theta12", "eps", e12),
        ("theta3", "delta", d3), ("theta9", "delta", d9), ("theta12", "delta", d12),
    ]:  # fmt: skip
        if value == 0:
            raise ValueError(f"paper_design: oscillator {name!r} has {quantity} = 0; eqs. (23)-(31) divide by it")
    w = omega
    p3 = (4 * c3_12 * (A3 - A12) + 4 * A3 * (e3 + d3) + A9**2 * c3_9) / (4 * A3**3 * e3)  # eq. (23)
    p9 = 1 / A9**2 + d9 / (A9**2 * e9)  # eq. (26)
    p12 = (4 * c12_3 * (A12 - A3) + 4 * A12 * (e12 + d12) + A9**2 * c12_9) / (4 * A12**3 * e12)  # (29)
    for name, value in (("theta3", p3), ("theta9", p9), ("theta12", p12)):
        if value < 0:
            raise ValueError(f"paper_design: oscillator {name!r} has p = {value:.6g} < 0")
    q = (e3 * p3 / (4 * d3 * w**2), e9 * p9 / (d9 * w**2), e12 * p12 / (4 * d12 * w**2))  # (25), (28), (31)
    c_velocity, c_product = paper_couplings(c3_9=c3_9, c9_3=c9_3, c3_12=c3_12, c12_3=c12_3, c9_12=c9_12, c12_9=c12_9)
    return HybridNetwork(
        eps=jnp.asarray(eps, dtype=float),
        p=jnp.asarray([p3, p9, p12]),
        delta=jnp.asarray(delta, dtype=float),
        q=jnp.asarray(q),
        Omega=jnp.asarray([2 * w, w, 2 * w]),  # eqs. (24), (27), (30)
        offset=jnp.asarray([theta3o, theta9o, theta12o], dtype=float),
        c_velocity=c_velocity,
        c_product=c_product,
        names=("theta3", "theta9", "theta12"),
        unit="deg",
    )


def target_trajectory(spec: DesignSpec | SwitchedSpec, t: ArrayLike) -> Array:
    """The designed target angles at times ``t`` (s), shape ``t.shape + (n,)`` (eqs. 6, 12-14, 20-22).

    For a :class:`SwitchedSpec` whose signal is the velocity of a fundamental oscillator with
    zero phase (the paper's hip), the half is picked by the sign of that target velocity:
    ``negative`` for ``0 < omega t <= pi`` modulo ``2 pi``, ``positive`` otherwise.
    """
    t = jnp.asarray(t, dtype=float)

    def one(s: DesignSpec) -> Array:
        def row(v):  # (n,) -> (1, ..., 1, n) against t[..., None]
            return jnp.reshape(v, (1,) * t.ndim + v.shape)

        arg = t[..., None] * row(np.asarray(s.ratio, dtype=float) * s.omega) + row(s.phase)
        return row(s.offset) + row(s.amplitude) * jnp.cos(arg)

    if isinstance(spec, DesignSpec):
        return one(spec)
    lead = spec.negative
    i = spec.signal_index
    if spec.signal != "velocity" or lead.ratio[i] != 1:
        raise ValueError("target_trajectory: switched targets need a velocity signal on a fundamental oscillator")
    arg = lead.omega * t + lead.phase[i]
    velocity_sign = -lead.amplitude[i] * jnp.sin(arg)
    return jnp.where((velocity_sign < 0)[..., None], one(spec.negative), one(spec.positive))
