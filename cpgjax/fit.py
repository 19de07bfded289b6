"""Fitting oscillator networks to gait cycles: the steady-state limit cycle against target joint curves.

A fit starts from a harmonic-balance design built from the target itself (:func:`paper_model`,
:func:`extended_model`) and minimises, with optax, over the network's parameters, a state ``y0``
and a period ``T``::

    loss = sum_J w_J min_s mean_t (y_J(t + s T) - target_J(t))^2           (deg^2, phase-aligned)
         + period_weight (T / T_target - 1)^2                               (the cycle's frequency)
         + periodicity_weight mean(((flow_T(y0) - y0) / scale)^2)           (y0 on a periodic orbit)

where ``y_J`` is the network's read-out of joint ``J`` (a signed sum of oscillator angles) over one
period from ``y0``. The minimum over the time shift ``s`` is exact: both curves are trigonometric
interpolants of their ``samples`` points, their mean squared difference is a sum over Fourier
harmonics (Parseval), and the best shift is found on the sample grid and refined by Newton's
method; by the envelope theorem its gradient is the gradient at the optimal shift, held fixed.

Gradients flow through the fixed-step RK4 integrator (:func:`cpgjax.network_step`, the in-step
switch location of switched networks included) by reverse-mode autodiff of one period in
``lax.scan``. That stores ``samples`` states and RK4 stages per lane, a few kilobytes, so a batch
of thousands of targets fits in memory, and every lane takes the same number of steps, which is
what ``vmap`` needs; an adaptive diffrax solve would make every lane wait for the slowest and
would need event handling at each switch. (``FitConfig.gradient="forward"`` takes the same
gradient in forward mode instead: one tangent per variable through a single pass, no backward one.)

The penalty form (``y0`` and ``T`` free, periodicity penalised) keeps the loss smooth and cheap.
The fitted orbit is then checked where it matters: :func:`fit` simulates ``settle_periods`` from
the fitted state, finds the limit cycle there by shooting (:func:`cpgjax.find_limit_cycle`) and
reports the RMS of *that* steady-state cycle, its period and its leading Floquet multiplier.

Constraints are parametrisations: eps, delta, p, q and Omega are optimised as logarithms (so they
stay positive), couplings that the design leaves at zero stay zero, every other coupling, offset and
the switch phase is free. All variables are scaled to order one, so one Adam learning rate suits
them all.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh
from jaxtyping import Array, ArrayLike

from .design import DesignSpec, design
from .limit_cycle import _states, find_limit_cycle
from .network import HybridNetwork, SwitchedNetwork
from .presets import PAPER_NAMES, TABLE_1, paper_cpg_spec
from .sharding import map_batch, stack
from .simulate import network_step

__all__ = [
    "DEFAULT_PERIOD",
    "FitConfig",
    "FitModel",
    "FitResult",
    "FitStatus",
    "MODELS",
    "aligned_cycles",
    "aligned_errors",
    "extended_model",
    "fit",
    "fourier_rms",
    "fourier_truncation",
    "knee_family",
    "minimise",
    "model_class_bound",
    "paper_model",
    "precompile",
    "transition",
]

#: Period (s) assumed for targets that do not give one (stride curves in percent): omega = 1 rad/s,
#: the paper's time scale. :func:`cpgjax.network.time_scale` moves a fit to any other cadence.
DEFAULT_PERIOD = 2 * math.pi

#: Positive parameters, optimised as log(x) / step: a unit change of the variable changes eps, p,
#: delta, q by e, Omega and the period by 5 %: frequencies must move much less than damping, or
#: the oscillators lose their frequency locking.
_LOG_FIELDS = {"eps": 1.0, "p": 1.0, "delta": 1.0, "q": 1.0, "Omega": 0.05}
_PERIOD_STEP = 0.05
_COUPLINGS = ("c_velocity", "c_product", "c_mixed")
_ANGLE_SCALE = 10.0  # degrees: offsets are optimised in units of 10 deg


def _forward_value_and_grad(loss: Callable) -> Callable:
    """``jax.value_and_grad(loss)`` in forward mode (``jax.jacfwd``: every variable's tangent
    at once, from one primal pass, whose value comes back as the auxiliary output)."""

    def value_and_grad(u, *args):
        grads, value = jax.jacfwd(lambda u: (loss(u, *args),) * 2, has_aux=True)(u)
        return value, grads

    return value_and_grad


_GRADIENTS = {"reverse": jax.value_and_grad, "forward": _forward_value_and_grad}


class FitStatus(enum.IntEnum):
    """Outcome of one target's fit: the first of these conditions that fails, in this order.
    ``CONVERGED`` needs all of them: a finite loss, a stable steady-state cycle whose period
    matches the target's, a result no worse than the harmonic-balance start, a plateaued loss.
    :attr:`FitResult.reasons` says, for each other status, by how much."""

    CONVERGED = 0
    NON_FINITE = 1  # the loss or its gradient turned non-finite: the lane stopped there
    NO_STABLE_CYCLE = 2  # from the fitted state the network settles on no stable cycle of the target's period
    NOT_CONVERGED = 3  # the loss still fell by more than ``tol`` over the last fifth of the iterations
    WORSE_THAN_START = 4  # the steady-state cycle's RMS is above the harmonic-balance start's (``worse_tol``)


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit`.

    ``samples``: RK4 steps (and samples) per period; ``steps``: optimiser iterations; the learning
    rate decays from ``learning_rate`` to ``learning_rate * final_fraction`` (cosine).
    ``tol``, ``abs_tol``: a target converged when its loss fell by less than ``tol`` times itself
    plus ``abs_tol`` (deg^2) over the last fifth of the iterations (and its steady-state cycle
    checks out). ``worse_tol``: a fit is worse than its start when its steady-state RMS (over all
    joints) exceeds the start's by more than this fraction plus ``worse_tol`` deg (float32 noise of
    the shooting). ``period_tol``: the steady-state period must be within this fraction of the
    target's. ``settle_periods``: periods
    simulated from the fitted state before the steady-state cycle is sought. ``chunks``: the
    iterations run in this many jitted pieces, between which progress is reported. ``unroll``: RK4
    steps per iteration of the loss's loop (``jax.lax.scan``'s ``unroll``): the same steps, fewer
    loop iterations; on a GPU each costs a few kernel launches, so unrolling runs faster and
    compiles slower (``benchmarks/bench_fit.py --unroll``). ``segments``: multiple shooting; the
    loss integrates the period as this many segments side by side, each from a state of its own
    among the variables, and the periodicity penalty joins each segment's end to the next one's
    start (the last to the first). The steps are the same, but the loop is ``segments`` times
    shorter, which is what a GPU waits for; 1 is single shooting from ``y0``. The fit is scored
    on its steady-state cycle from the first segment's state either way. ``gradient``: how the
    loss is differentiated: ``"reverse"`` (backpropagation through the loop: one pass forward,
    one back) or ``"forward"`` (forward mode: one tangent per variable carried through a single
    pass; the same gradient with no backward loop, but as many tangents as a lane has
    variables, 80 for the paper model, about 10x the reverse mode's time on a CPU: for a GPU
    whose time goes to the loop's kernels rather than to arithmetic, ``benchmarks/README.md``).
    ``remat``: in reverse mode, recompute each RK4 step in the backward pass
    (``jax.checkpoint``) instead of storing its intermediates: the loop then stacks only the
    states, 5 arrays per step for the paper model instead of 314, at one more step's arithmetic
    backward; the same gradient. On by default: on one H200 it took 1000 targets' 1500 steps from
    55.7 to 17.4 s (warm), and on a CPU it makes no difference beyond the run-to-run spread.
    """

    samples: int = 128
    steps: int = 1500
    learning_rate: float = 0.005
    final_fraction: float = 0.02
    period_weight: float = 1e4
    periodicity_weight: float = 1e4
    tol: float = 5e-3
    abs_tol: float = 1e-3
    worse_tol: float = 5e-3
    period_tol: float = 0.02
    settle_periods: int = 30
    chunks: int = 10
    unroll: int = 1
    segments: int = 1
    gradient: str = "reverse"
    remat: bool = True

    def __post_init__(self):
        if not isinstance(self.remat, bool):
            raise ValueError(f"FitConfig: remat must be True or False, got {self.remat!r}")
        if self.gradient not in _GRADIENTS:
            raise ValueError(f"FitConfig: gradient must be one of {sorted(_GRADIENTS)}, got {self.gradient!r}")
        for key, low in (
            ("samples", 16),
            ("steps", 1),
            ("settle_periods", 0),
            ("chunks", 1),
            ("unroll", 1),
            ("segments", 1),
        ):
            value = getattr(self, key)
            if int(value) != value or value < low:
                raise ValueError(f"FitConfig: {key} must be an integer >= {low}, got {value}")
        for key in ("learning_rate", "period_weight", "periodicity_weight", "tol", "worse_tol", "period_tol"):
            if not getattr(self, key) > 0:
                raise ValueError(f"FitConfig: {key} must be > 0, got {getattr(self, key)}")
        if not 0 < self.final_fraction <= 1:
            raise ValueError(f"FitConfig: final_fraction must be in (0, 1], got {self.final_fraction}")
        if self.steps % self.chunks:
            raise ValueError(f"FitConfig: steps={self.steps} must be a multiple of chunks={self.chunks}")
        if self.samples % self.segments:
            raise ValueError(f"FitConfig: samples={self.samples} must be a multiple of segments={self.segments}")


@dataclasses.dataclass(frozen=True)
class FitModel:
    """A network to fit and how it reads out joints.

    ``network``: the start, a harmonic-balance design in degrees at the target's frequency;
    ``y0``: its designed state at phase zero, shape ``(2, n)``; ``readout``: ``(J, n)``, joint ``J``
    is ``readout[J] @ theta``; ``joints``: the joint names in read-out order; ``period``: the
    target period in seconds; ``name``: the model's name (``"paper"``, ``"extended"``);
    ``harmonics``: per joint, the highest multiple of the gait frequency among the oscillators it
    reads out (the size of the Fourier truncation it is compared with, :func:`fourier_rms`).
    """

    name: str
    network: HybridNetwork | SwitchedNetwork
    y0: np.ndarray
    readout: np.ndarray
    joints: tuple[str, ...]
    period: float
    harmonics: tuple[int, ...] = ()


def fourier_truncation(curves: np.ndarray, harmonics: Sequence[int]) -> np.ndarray:
    """The ``K``-harmonic Fourier truncation of one uniformly sampled cycle ``curves`` ``(M, J)``:
    per joint ``j`` the mean and the first ``K = harmonics[j]`` harmonics, the rest dropped."""
    curves = np.asarray(curves, dtype=float)
    if len(harmonics) != curves.shape[1] or any(int(k) != k or k < 0 for k in harmonics):
        raise ValueError(f"fourier_truncation: need one integer >= 0 per joint ({curves.shape[1]}), got {harmonics}")
    f = np.fft.rfft(curves, axis=0)
    k = np.arange(f.shape[0])[:, None]
    return np.fft.irfft(np.where(k <= np.asarray(harmonics)[None, :], f, 0.0), curves.shape[0], axis=0)


def fourier_rms(curves: np.ndarray, harmonics: Sequence[int]) -> np.ndarray:
    """RMS (deg) per joint of :func:`fourier_truncation` against the cycle itself, ``(J,)``: the
    baseline of a model whose joint ``j`` is built of oscillators up to ``harmonics[j]`` times the
    gait frequency (a sum of that many harmonics fits a cycle no better than its truncation)."""
    curves = np.asarray(curves, dtype=float)
    return np.sqrt(np.mean((fourier_truncation(curves, harmonics) - curves) ** 2, axis=0))


# --- the waveform families and the harmonic-balance starts -------------------------------------


def _target_period(target) -> float:
    return float(target.period_s) if target.period_s else DEFAULT_PERIOD


def _curves(target, joints: Sequence[str], samples: int) -> np.ndarray:
    """The target's joint curves on ``samples`` uniform phases, ``(samples, J)`` degrees."""
    return np.asarray(target.resample(samples).array(list(joints)), dtype=float)


def _hip_phase(hip: np.ndarray) -> float:
    """alpha with ``hip ~ o + A cos(2 pi m / M + alpha)``: the first harmonic's phase."""
    return float(np.angle(np.fft.rfft(hip)[1]))


def knee_family(knee: np.ndarray, hip_phase: float = 0.0, grid: int = 180) -> dict:
    """Least-squares fit of the paper's knee waveform family to one cycle of samples ``(M,)``.

    With the hip at ``o + A cos(wt)`` (time shifted by ``hip_phase``), the paper's switched knee
    is a raised cosine at twice the frequency in each half of the hip cycle,
    ``o_h + a_h cos(2 (wt - phi))`` for ``wt - phi`` in ``(0, pi]`` (h = 1, hip velocity negative)
    and ``(pi, 2 pi]`` (h = 2), joined where both have zero slope (the paper's Table 2, eqs. 20-22,
    has ``phi = 0``). Continuity at the joins fixes ``o_2 = o_1 + a_1 - a_2``; the switch phase
    ``phi`` is searched on a grid of ``grid`` values and refined tenfold, the rest is linear least
    squares. Returns ``{"phi", "amplitude": (a_1, a_2), "offset": (o_1, o_2), "curve", "rms"}``.
    """
    m = knee.size
    wt = 2 * np.pi * np.arange(m) / m + hip_phase  # hip-aligned phase of each sample

    def solve(phis):  # every switch phase of ``phis`` at once: the RMS, coefficients and curves
        arg = np.mod(wt - phis[:, None], 2 * np.pi)
        first = (arg > 0) & (arg <= np.pi)
        c = np.cos(2 * arg)
        # unknowns (o_1, a_1, a_2): half 1 = o_1 + a_1 c, half 2 = o_1 + a_1 + a_2 (c - 1)
        basis = np.stack([np.ones_like(c), np.where(first, c, 1.0), np.where(first, 0.0, c - 1.0)], -1)
        coef = np.linalg.pinv(basis) @ knee  # the minimum-norm least-squares solution, as lstsq's
        curves = (basis @ coef[..., None])[..., 0]
        return np.sqrt(np.mean((curves - knee) ** 2, -1)), coef, curves

    phis = np.linspace(0, np.pi, grid, endpoint=False)  # phi and phi + pi give the same family
    best = phis[int(np.argmin(solve(phis)[0]))]
    fine = best + np.linspace(-np.pi / grid, np.pi / grid, 21)
    rms, coef, curves = solve(fine)
    i = int(np.argmin(rms))
    o1, a1, a2 = (float(x) for x in coef[i])
    return {
        "phi": float(fine[i]),
        "amplitude": (a1, a2),
        "offset": (o1, o1 + a1 - a2),
        "curve": curves[i],
        "rms": float(rms[i]),
    }


def model_class_bound(target, joints: Sequence[str] = ("hip", "knee"), samples: int = 128) -> dict[str, float]:
    """The best RMS (deg) per joint that the paper's waveform family reaches on ``target``.

    The hip (and any ratio-1 joint, ``theta9``) is a sinusoid at the gait frequency: its best fit
    is the first Fourier harmonic. Knees (``knee``, ``theta3``, ``theta12``) are the switched
    raised-cosine family of :func:`knee_family`. The network's limit cycle is not bound to these
    waveforms, so a fit can come below them; this is the reference of Pina Filho & Dutra's model
    class, not a hard limit of the dynamics.
    """
    curves = _curves(target, joints, samples)
    out = {}
    for j, joint in enumerate(joints):
        x = curves[:, j]
        if joint in ("hip", "theta9"):
            f = np.fft.rfft(x)
            f[2:] = 0
            out[joint] = float(np.sqrt(np.mean((np.fft.irfft(f, x.size) - x) ** 2)))
        elif joint in ("knee", "theta3", "theta12"):
            out[joint] = knee_family(x)["rms"]
        else:
            raise ValueError(f"model_class_bound: the paper's CPG has no joint {joint!r}; it has hip and knee")
    return out


def paper_model(target, joints: Sequence[str] | None = None, samples: int = 128) -> FitModel:
    """The paper's switched 3-oscillator CPG (eqs. 17-22), designed for ``target`` by harmonic balance.

    ``joints``: ``("hip", "knee")`` of gait data (default; read out as ``theta9`` and ``theta3``),
    or the oscillator names ``theta3``, ``theta9``, ``theta12`` of the paper's own targets. The
    hip's sinusoid and the knee family of :func:`knee_family` fitted to the target give the
    amplitudes, offsets, knee phase and switch phase of both half-cycle designs; ``theta12`` (the
    other leg's knee, sign-reversed as in Table 2) is the knee half a cycle later. eps, delta and
    the couplings are Table 1's, scaled with the gait frequency (they are rates at 1 rad/s).
    """
    joints = _joints(target, joints, ("hip", "knee") if "hip" in target.joints else PAPER_NAMES)
    names = {"hip": "theta9", "knee": "theta3"}
    oscillators = [names.get(j, j) for j in joints]
    if not set(oscillators) <= set(PAPER_NAMES) or len(set(oscillators)) != len(oscillators):
        raise ValueError(
            f"paper_model: joints {tuple(joints)} are not joints of the paper's CPG; it reads out hip and knee"
            f" (or its oscillators {PAPER_NAMES}); use the extended model for others"
        )
    curves = _curves(target, joints, samples)
    by_osc = dict(zip(oscillators, curves.T, strict=True))
    period = _target_period(target)
    omega = 2 * math.pi / period
    if "theta9" in by_osc:
        hip = by_osc["theta9"]
        alpha = _hip_phase(hip)
        amp_hip, off_hip = 2 * np.abs(np.fft.rfft(hip)[1]) / hip.size, float(np.mean(hip))
    else:
        alpha, amp_hip, off_hip = 0.0, 50.0, 0.0  # Table 2's hip
    knee_key = "theta3" if "theta3" in by_osc else "theta12"
    if knee_key in by_osc:
        fam = knee_family(by_osc[knee_key], alpha)
        sign = 1.0 if knee_key == "theta3" else -1.0
        if knee_key == "theta12":  # theta3 is minus theta12 half a cycle earlier: the halves swap
            fam = {**fam, "amplitude": fam["amplitude"][::-1], "offset": fam["offset"][::-1]}
        (a1, a2), (o1, o2) = (sign * np.asarray(fam["amplitude"])), (sign * np.asarray(fam["offset"]))
        phi = fam["phi"]
    else:
        (a1, a2), (o1, o2), phi = (-29.0, -10.0), (32.0, 13.0), 0.0  # Table 2's knee
    knee_phase = -2 * phi
    # Table 1's rates hold at 1 rad/s: scaled with omega, the design is the paper's, time-scaled
    table_1 = {k: tuple(x * omega for x in v) if isinstance(v, tuple) else v * omega for k, v in TABLE_1.items()}

    def half(a3, o3, a12, o12) -> dict:
        return {"amplitude": (a3, amp_hip, a12), "offset": (o3, off_hip, o12), "phase": (knee_phase, 0.0, knee_phase)}

    # theta12 = -theta3 half a cycle later: in half 1 it takes theta3's half-2 curve, sign-reversed
    table_2 = {"half_1": half(a1, o1, -a2, -o2), "half_2": half(a2, o2, -a1, -o1)}
    spec = paper_cpg_spec(omega, table_1=table_1, table_2=table_2)
    net = design(spec)
    net = SwitchedNetwork(negative=net.negative, positive=net.positive, signal_index=1, switch_phase=phi)
    # the designed state at wt = 0 (just inside half 2, the hip at its maximum)
    theta = np.array([o2 + a2 * np.cos(knee_phase), off_hip + amp_hip, -(o1 + a1 * np.cos(knee_phase))])
    dtheta = np.array([-2 * omega * a2 * np.sin(knee_phase), 0.0, 2 * omega * a1 * np.sin(knee_phase)])
    readout = np.zeros((len(joints), 3))
    for j, osc in enumerate(oscillators):
        readout[j, PAPER_NAMES.index(osc)] = 1.0
    harmonics = tuple(1 if osc == "theta9" else 2 for osc in oscillators)  # the knees run at twice the hip's
    return FitModel("paper", net, np.stack([theta, dtheta]), readout, tuple(joints), period, harmonics)


def extended_model(
    target, joints: Sequence[str] | None = None, harmonics: int = 4, samples: int = 128, damping: float = 0.1
) -> FitModel:
    """A network with ``harmonics`` oscillators per joint, at 1, 2, ... times the gait frequency.

    Joint ``J`` reads out as the sum of its oscillators ``J1 ... JK``. Coupling, after eq. (11):
    the fundamentals of the other joints are velocity-coupled to the first joint's (eq. 5, one
    way: the first joint leads); an even harmonic ``Jk`` is product-coupled to ``J(k/2)`` (eq. 11: ``theta' x`` at
    twice the frequency), an odd one to the pair ``J1``, ``J(k-1)`` (the mixed product of
    :mod:`cpgjax.network`). The harmonic balance designs every oscillator to the target's Fourier
    harmonic of its order, with eps = delta = ``damping`` omega. Each coupling's sign makes its
    forcing feed the driven oscillator (``C_h > 0`` in :mod:`cpgjax.design`), the branch of
    frequency locking that is stable (the other sign gave Floquet multipliers above 1 on Winter's
    curves); its size adds a quarter of the damping term (half for the fundamentals).
    """
    if int(harmonics) != harmonics or harmonics < 1:
        raise ValueError(f"extended_model: harmonics must be an integer >= 1, got {harmonics}")
    joints = _joints(target, joints, target.joints)
    curves = _curves(target, joints, samples)
    period = _target_period(target)
    omega = 2 * math.pi / period
    coef = np.fft.rfft(curves, axis=0) / samples  # (K, J)
    alpha0 = float(np.angle(coef[1, 0]))  # time origin: the first joint's fundamental at phase 0
    k = np.arange(1, harmonics + 1)
    amp = np.maximum(2 * np.abs(coef[1 : harmonics + 1]), 0.05)  # (H, J); the balance divides by A
    phase = np.angle(coef[1 : harmonics + 1]) - k[:, None] * alpha0
    n = harmonics * len(joints)

    def index(j, h):  # oscillator of joint j at harmonic h (1-based)
        return j * harmonics + h - 1

    eps = np.full(n, damping * omega)
    ratio = tuple(int(h) for _ in joints for h in k)
    A = np.asarray([amp[h - 1, j] for j in range(len(joints)) for h in k])
    alpha = np.asarray([phase[h - 1, j] for j in range(len(joints)) for h in k])
    c_velocity = np.zeros((n, n))
    c_product = np.zeros((n, n))
    mixed, c_mixed = [], []
    strength = 0.25 * 2 * damping * omega  # a quarter of (eps + delta)
    for j in range(len(joints)):
        if j:
            # the first joint's fundamental leads; the forcing part -c theta_0' adds to C (> 0)
            c_velocity[index(j, 1), index(0, 1)] = -np.sign(np.cos(alpha[index(j, 1)] - alpha[0]) or 1.0) * 2 * strength
        for h in range(2, harmonics + 1):
            i = index(j, h)
            src = (index(j, h // 2),) * 2 if h % 2 == 0 else (index(j, 1), index(j, h - 1))
            d = alpha[i] - alpha[src[0]] - alpha[src[1]]
            # sign and size so that the coupling adds a quarter of the damping term to C_h (> 0)
            value = np.sign(np.cos(d) or 1.0) * 2 * strength * A[i] * ratio[i] / (ratio[src[0]] * A[src[0]] * A[src[1]])
            if h % 2 == 0:
                c_product[i, src[0]] = value
            else:
                mixed.append((i, *src))
                c_mixed.append(value)
    spec = DesignSpec(
        amplitude=A,
        offset=np.asarray([np.mean(curves[:, j]) if h == 1 else 0.0 for j in range(len(joints)) for h in k]),
        phase=alpha,
        eps=eps,
        delta=eps,
        ratio=ratio,
        omega=omega,
        c_velocity=c_velocity,
        c_product=c_product,
        mixed=tuple(mixed),
        c_mixed=np.asarray(c_mixed),
        names=tuple(f"{joint}{h}" for joint in joints for h in k),
        unit="deg",
    )
    net = design(spec)
    theta = np.asarray(spec.offset) + A * np.cos(alpha)
    dtheta = -A * np.asarray(ratio) * omega * np.sin(alpha)
    readout = np.zeros((len(joints), n))
    for j in range(len(joints)):
        readout[j, index(j, 1) : index(j, harmonics) + 1] = 1.0
    return FitModel(
        "extended", net, np.stack([theta, dtheta]), readout, tuple(joints), period, (int(harmonics),) * len(joints)
    )


def _joints(target, joints, default) -> tuple[str, ...]:
    joints = tuple(default if joints is None else joints)
    missing = [j for j in joints if j not in target.joints]
    if missing or not joints:
        raise ValueError(f"fit: target {target.name!r} has no joint(s) {missing or joints}; it has {target.joints}")
    return joints


#: Model builders by name: ``MODELS[name](target, joints)`` -> :class:`FitModel`.
MODELS: dict[str, Callable[..., FitModel]] = {"paper": paper_model, "extended": extended_model}


# --- the loss ----------------------------------------------------------------------------------


def _parseval_weights(samples: int) -> np.ndarray:
    c = np.full(samples // 2 + 1, 2.0)
    c[0] = 1.0
    if samples % 2 == 0:
        c[-1] = 1.0
    return c


def aligned_errors(curves: Array, target: Array, weights: Array | None = None) -> tuple[Array, Array]:
    """Per-joint mean squared error (deg^2) between ``curves`` and ``target`` (both ``(M, J)``, one
    uniformly sampled cycle) at the time shift that minimises the weighted sum, and that shift
    as a fraction of the cycle (``curves`` shifted forward by it match ``target``).

    Exact for trigonometric interpolants: mean squared errors are sums over harmonics (Parseval)
    and a shift is a phase factor per harmonic. The shift is searched on the sample grid and
    refined by three Newton steps; it carries no gradient (envelope theorem).
    """
    m, j = curves.shape
    weights = jnp.full((j,), 1.0 / j) if weights is None else jnp.asarray(weights)
    f = jnp.fft.rfft(curves, axis=0) / m
    g = jnp.fft.rfft(target, axis=0) / m
    c = jnp.asarray(_parseval_weights(m))
    k = jnp.arange(f.shape[0])
    cross = jax.lax.stop_gradient(c * jnp.sum(weights[None, :] * f * jnp.conj(g), -1))  # (K,)
    grid = jnp.arange(m) / m
    corr = jnp.real(jnp.exp(2j * jnp.pi * grid[:, None] * k[None, :]) @ cross)
    s = grid[jnp.argmax(corr)]
    for _ in range(3):
        rot = cross * jnp.exp(2j * jnp.pi * k * s)
        d1 = jnp.real(jnp.sum(2j * jnp.pi * k * rot))
        d2 = jnp.real(jnp.sum(-((2 * jnp.pi * k) ** 2) * rot))
        s = jnp.where(d2 < 0, s - d1 / jnp.where(d2 < 0, d2, -1.0), s)
    s = jax.lax.stop_gradient(s)
    shifted = f * jnp.exp(2j * jnp.pi * k * s)[:, None]
    mse = jnp.sum(c[:, None] * jnp.abs(shifted - g) ** 2, 0)
    return mse, jnp.mod(s, 1.0)


class _Problem(eqx.Module):
    """Per-target constants of the loss (one lane of a batch)."""

    target: Array  # (M, J) degrees
    weights: Array  # (J,)
    period: Array  # target period, s
    state_scale: Array  # (2, n): half-range of each angle, and of each velocity, on the design
    coupling_scale: dict
    coupling_mask: dict
    readout: Array  # (J, n)


def _networks(net):
    return (net.negative, net.positive) if isinstance(net, SwitchedNetwork) else (net,)


def _encode(net, y0, period, problem: _Problem) -> dict:
    u = {"y0": y0 / problem.state_scale, "log_period": jnp.log(period / problem.period) / _PERIOD_STEP}
    for h, part in enumerate(_networks(net)):
        for key, step in _LOG_FIELDS.items():
            u[f"{key}{h}"] = jnp.log(jnp.maximum(getattr(part, key), 1e-30)) / step
        u[f"offset{h}"] = part.offset / _ANGLE_SCALE
        for key in _COUPLINGS:
            u[f"{key}{h}"] = getattr(part, key) / problem.coupling_scale[f"{key}{h}"]
    if isinstance(net, SwitchedNetwork):
        u["switch_phase"] = jnp.asarray(0.0 if net.switch_phase is None else net.switch_phase)
    return u


def _decode(u: dict, template, problem: _Problem):
    parts = []
    for h, part in enumerate(_networks(template)):
        values = {key: jnp.exp(u[f"{key}{h}"] * step) for key, step in _LOG_FIELDS.items()}
        values["offset"] = u[f"offset{h}"] * _ANGLE_SCALE
        for key in _COUPLINGS:
            name = f"{key}{h}"
            values[key] = u[name] * problem.coupling_scale[name] * problem.coupling_mask[name]
        parts.append(dataclasses.replace(part, **values))
    net = parts[0]
    if isinstance(template, SwitchedNetwork):
        net = dataclasses.replace(template, negative=parts[0], positive=parts[1], switch_phase=u["switch_phase"])
    return net, u["y0"] * problem.state_scale, jnp.exp(u["log_period"] * _PERIOD_STEP) * problem.period


def _orbit_errors(
    net, y0: Array, period, problem: _Problem, samples: int, unroll: int = 1, remat: bool = False
) -> tuple[Array, Array]:
    """Per-joint aligned mean squared error of the orbit from ``y0`` over ``period``, and the
    state after it (``unroll``, ``remat``: :class:`FitConfig`'s)."""
    ys = _states(net, y0.reshape(-1), period / samples, samples, unroll=unroll, remat=remat)
    ys = ys.reshape((samples + 1,) + y0.shape)
    mse, _ = aligned_errors(ys[:-1, 0, :] @ problem.readout.T, problem.target, problem.weights)
    return mse, ys[-1]


def _segment_errors(net, starts: Array, period, problem: _Problem, samples: int, unroll: int = 1, remat: bool = False):
    """:func:`_orbit_errors` by multiple shooting: ``starts`` ``(S, 2, n)``, segment ``s``
    integrated over ``period / S`` from ``starts[s]``, all at once. Returns the errors of the
    segments' orbit, joined in order, and each segment's end ``(S, 2, n)``."""
    count, shape = starts.shape[0], starts.shape[1:]
    m = samples // count
    ys = jax.vmap(lambda y: _states(net, y.reshape(-1), period / samples, m, unroll=unroll, remat=remat))(starts)
    ys = ys.reshape((count, m + 1) + shape)
    curves = ys[:, :-1, 0, :].reshape((samples, shape[1])) @ problem.readout.T
    mse, _ = aligned_errors(curves, problem.target, problem.weights)
    return mse, ys[:, -1]


def _loss(u: dict, template, problem: _Problem, config: FitConfig) -> Array:
    net, y0, period = _decode(u, template, problem)
    if config.segments == 1:
        mse, end = _orbit_errors(net, y0, period, problem, config.samples, config.unroll, config.remat)
        periodic = jnp.mean(((end - y0) / problem.state_scale) ** 2)
    else:
        starts = jnp.concatenate([y0[None], u["starts"] * problem.state_scale[None]])  # (S, 2, n)
        mse, ends = _segment_errors(net, starts, period, problem, config.samples, config.unroll, config.remat)
        periodic = jnp.mean(((ends - jnp.roll(starts, -1, axis=0)) / problem.state_scale[None]) ** 2)
    return (
        jnp.sum(problem.weights * mse)
        + config.period_weight * (period / problem.period - 1) ** 2
        + config.periodicity_weight * periodic
    )


def _problem(model: FitModel, target_curves: np.ndarray, state_scale: np.ndarray) -> _Problem:
    """One lane's constants, in numpy: :func:`cpgjax.sharding.stack` moves a batch of them to the
    device at once."""
    nets = _networks(model.network)
    scale, mask = {}, {}
    for h, part in enumerate(nets):
        for key in _COUPLINGS:
            c = np.asarray(getattr(part, key))
            scale[f"{key}{h}"] = np.where(c != 0, np.abs(c), 1.0)
            mask[f"{key}{h}"] = (c != 0).astype(float)
    j = len(model.joints)
    return _Problem(
        target=np.asarray(target_curves),
        weights=np.full((j,), 1.0 / j),
        period=np.asarray(model.period),
        state_scale=np.asarray(state_scale, dtype=float),
        coupling_scale=scale,
        coupling_mask=mask,
        readout=np.asarray(model.readout),
    )


def _optimizer(config: FitConfig) -> optax.GradientTransformation:
    schedule = optax.cosine_decay_schedule(config.learning_rate, config.steps, alpha=config.final_fraction)
    return optax.adam(schedule)


def _like(shapes):
    """Zeros of the shapes and dtypes of ``shapes`` (:func:`jax.eval_shape`'s), for lowering a
    jitted function ahead of the arguments it will get. (Jit's cache also tells a weakly typed
    array from another of its dtype; the fit's variables and optimiser state have none.)"""
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def _compile_aside(pool: ThreadPoolExecutor, fn, *args) -> Future:
    """Lower the jitted ``fn`` for ``args`` in this thread (under its JAX settings: default device,
    x64) and compile it in ``pool``'s. XLA compiles without Python's lock, so this runs beside
    whatever this thread does next, and a call of ``fn`` on arguments like ``args`` then finds
    the executable in jit's cache. Wait for the future before that call, or it compiles again."""
    return pool.submit(fn.lower(*args).compile)


def _lanes(u) -> int:
    return jax.tree.leaves(u)[0].shape[0]


@eqx.filter_jit
def _begin(loss: Callable, u, template, problems, config: FitConfig):
    """The optimiser's state and the loss of every lane at the start (one compiled call)."""
    losses = jax.vmap(lambda u, t, p: loss(u, t, p, config))(u, template, problems)
    return jax.vmap(_optimizer(config).init)(u), losses


@eqx.filter_jit
def _run_chunk(loss: Callable, u, opt_state, bad, template, problem, config: FitConfig, length: int, mesh):
    optimizer = _optimizer(config)

    def one(u, opt_state, bad, template, problem):
        def step(carry, _):
            u, opt_state, bad = carry
            value, grads = _GRADIENTS[config.gradient](loss)(u, template, problem, config)
            finite = jnp.isfinite(value) & jnp.all(
                jnp.asarray([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grads)])
            )
            updates, new_state = optimizer.update(grads, opt_state, u)
            new_u = optax.apply_updates(u, updates)
            keep = lambda a, b: jax.tree.map(lambda x, y: jnp.where(finite & ~bad, x, y), a, b)  # noqa: E731
            bad = bad | ~finite
            return (keep(new_u, u), keep(new_state, opt_state), bad), jnp.where(bad, jnp.nan, value)

        (u, opt_state, bad), losses = jax.lax.scan(step, (u, opt_state, bad), None, length=length)
        return u, opt_state, bad, losses

    return map_batch(jax.vmap(one), mesh, u, opt_state, bad, template, problem)


def precompile(
    pool: ThreadPoolExecutor, loss: Callable, u, template, problems, config: FitConfig, mesh: Mesh | None = None
) -> tuple[Future, ...]:
    """Start compiling :func:`minimise`'s two jitted pieces in ``pool`` for variables shaped and
    typed like ``u`` (a stand-in for the start that is still being computed) and these
    ``template`` and ``problems``. Pass the futures as :func:`minimise`'s ``compiling``: the
    optimiser's loop then compiles while this thread finds the start (a GPU's fit spends as long
    compiling as iterating: ``benchmarks/README.md``)."""
    opt_state = _like(jax.eval_shape(jax.vmap(_optimizer(config).init), u))  # _begin's, without tracing the loss
    bad = jnp.zeros(_lanes(u), bool)
    length = config.steps // config.chunks
    return (
        _compile_aside(pool, _begin, loss, u, template, problems, config),
        _compile_aside(pool, _run_chunk, loss, u, opt_state, bad, template, problems, config, length, mesh),
    )


def minimise(
    loss: Callable,
    u,
    template,
    problems,
    config: FitConfig,
    progress: Callable[[int, int], None] | None = None,
    mesh: Mesh | None = None,
    compiling: Sequence[Future] = (),
) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """The fitting engine's optimiser: Adam (:class:`FitConfig`'s schedule) on every lane of a
    batch at once. ``loss(u, template, problem, config)`` is one lane's scalar loss of the
    variables ``u`` (a pytree of order-one arrays), the lane's ``template`` and constants
    ``problem``; ``u``, ``template`` and ``problems`` carry a leading batch axis. Runs
    ``config.steps`` iterations in ``config.chunks`` jitted pieces (``progress(done, total)``
    after each). A lane whose loss or gradient turns non-finite stops there, the others go on.
    ``compiling``: :func:`precompile`'s futures, waited for before the first piece runs.

    Returns the final ``u``, the loss history ``(B, chunks + 1)`` (start, then the end of each
    chunk), the iterations with a finite loss per lane, and the plateau flag of
    :class:`FitConfig` (the loss fell by less than ``tol`` times itself plus ``abs_tol`` over the
    last fifth of the chunks). With ``mesh`` (:func:`cpgjax.sharding.batch_mesh`), the lanes
    are split over its devices.
    """
    for future in compiling:
        future.result()
    opt_state, first = _begin(loss, u, template, problems, config)
    bad = jnp.zeros(_lanes(u), bool)
    length = config.steps // config.chunks
    history = [np.asarray(first)]
    iterations = np.zeros(bad.shape[0], int)  # steps with a finite loss: a failing lane stops early
    for chunk in range(config.chunks):
        u, opt_state, bad, losses = _run_chunk(loss, u, opt_state, bad, template, problems, config, length, mesh)
        history.append(np.asarray(losses[:, -1]))
        iterations += np.sum(np.isfinite(np.asarray(losses)), axis=1)
        if progress is not None:
            progress((chunk + 1) * length, config.steps)
    history = np.stack(history, 1)
    tail = max(1, config.chunks // 5)
    plateau = (history[:, -tail - 1] - history[:, -1]) <= config.tol * np.abs(history[:, -1]) + config.abs_tol
    return u, history, iterations, plateau


# --- results -----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FitResult:
    """The fits of a batch of targets (numpy arrays with a leading batch axis ``B``).

    ``rms_deg`` (``(B, J)``): phase-aligned RMS of the steady-state limit cycle, found by
    shooting from the fitted state after ``settle_periods``, against the target;
    ``design_rms_deg``: the same for the harmonic-balance start; ``fit_rms_deg``: the RMS of the
    fitted orbit, one period shot whole from the fitted state (the loss's orbit when
    ``segments`` is 1). ``period`` and ``cycle_period``: the fitted and the steady-state
    periods (s), ``target_period`` the target's; ``multiplier``: the steady-state cycle's leading
    Floquet multiplier (modulus); ``loss``: the final loss; ``history``: the loss at the start and
    at the end of each chunk, ``(B, chunks + 1)``; ``iterations``: optimiser steps taken; ``status``:
    :class:`FitStatus` codes and ``reasons`` why a status is not ``CONVERGED`` (``""`` where it
    is); ``fourier_rms_deg``: the baseline, the RMS of the target's Fourier truncation at
    ``harmonics`` (per joint, the model's size: :func:`fourier_rms`); ``network``: the fitted
    networks (a batched pytree) and ``y0`` their fitted states.
    """

    names: tuple[str, ...]
    joints: tuple[str, ...]
    model: str
    network: HybridNetwork | SwitchedNetwork
    y0: np.ndarray
    period: np.ndarray
    target_period: np.ndarray
    cycle_period: np.ndarray
    multiplier: np.ndarray
    loss: np.ndarray
    history: np.ndarray
    rms_deg: np.ndarray
    fit_rms_deg: np.ndarray
    design_rms_deg: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    cycles: np.ndarray  # (B, M, J) steady-state read-out, aligned to the target's time origin
    design_cycles: np.ndarray  # (B, M, J) the same for the harmonic-balance start
    fourier_rms_deg: np.ndarray  # (B, J) the K-harmonic Fourier truncation's RMS
    harmonics: tuple[int, ...]  # (J,) the K of each joint
    reasons: tuple[str, ...]  # (B,) why not converged ("" where converged)

    @property
    def converged(self) -> np.ndarray:
        return self.status == FitStatus.CONVERGED

    @property
    def improvement_deg(self) -> np.ndarray:
        """The start's RMS minus the fit's, per joint ``(B, J)``: what the fitting gained (deg)."""
        return self.design_rms_deg - self.rms_deg

    def network_at(self, i: int):
        """The fitted network of target ``i``."""
        return jax.tree.map(lambda x: x[i], self.network)


@eqx.filter_jit
def _fit_errors(net, y0, period, problems: _Problem, samples: int, mesh: Mesh | None) -> Array:
    """Per lane, the fitted orbit's mean squared errors inside the loss, ``(B, J)``."""
    errors = jax.vmap(lambda n, y, T, p: _orbit_errors(n, y, T, p, samples)[0])
    return map_batch(errors, mesh, net, y0, period, problems)


def _cycles(net, y0, period, config: FitConfig, mesh: Mesh | None):
    return find_limit_cycle(
        net,
        y0,
        period=period,
        steps_per_period=config.samples,
        settle_periods=config.settle_periods,
        tol=1e-4,  # float32: 1e-5 is out of reach for networks of a dozen oscillators
        throw=False,
        mesh=mesh,
    )


def aligned_cycles(curves: Array, targets: Array, weights: Array | None = None) -> tuple[Array, Array, Array]:
    """:func:`aligned_errors` over a batch: ``curves`` and ``targets`` ``(B, M, J)``, ``weights``
    ``(B, J)`` or None. Returns the per-joint mean squared errors ``(B, J)``, the shifts
    ``(B,)`` (fractions of the cycle) and the curves shifted to their targets' time origin
    ``(B, M, J)`` (exactly, as trigonometric interpolants)."""
    mse, shift = jax.vmap(aligned_errors, in_axes=(0, 0, None if weights is None else 0))(curves, targets, weights)
    m = curves.shape[1]
    k = jnp.fft.rfftfreq(m, 1.0 / m)
    spectrum = jnp.fft.rfft(curves, axis=1) * jnp.exp(2j * jnp.pi * k[None, :] * shift[:, None])[..., None]
    return mse, shift, jnp.fft.irfft(spectrum, m, axis=1)


@eqx.filter_jit
def _cycle_errors(cycle, problems: _Problem) -> tuple[Array, Array, Array]:
    """Per lane: the RMS per joint (deg) of a batch of limit cycles' read-outs against the
    targets, the read-outs shifted to the targets' time origin, ``(B, M, J)`` (NaN where no
    cycle was found), and the cycles' leading Floquet multipliers (modulus)."""
    curves = jnp.einsum("bmn,bjn->bmj", cycle.orbit[:, :, 0, :], problems.readout)
    mse, _, aligned = aligned_cycles(curves, problems.target, problems.weights)
    return jnp.sqrt(mse), aligned, jnp.abs(cycle.leading_multiplier)


@eqx.filter_jit
def _start_variables(template, y: Array, period: Array, problems: _Problem, config: FitConfig) -> dict:
    """The optimiser's variables at the states ``y`` and periods ``period``; with segments,
    their starts on the orbit from there."""
    u = jax.vmap(_encode)(template, y, period, problems)
    if config.segments > 1:
        m = config.samples // config.segments

        def starts(net, y, period, problem):
            ys = _states(net, y.reshape(-1), period / config.samples, config.samples - m)[m::m]
            return ys.reshape((config.segments - 1,) + y.shape) / problem.state_scale[None]

        u["starts"] = jax.vmap(starts)(template, y, period, problems)
    return u


_decode_batch = eqx.filter_jit(jax.vmap(_decode))


def fit(
    models: FitModel | Sequence[FitModel],
    targets,
    *,
    names: Sequence[str] | None = None,
    config: FitConfig = FitConfig(),
    progress: Callable[[int, int], None] | None = None,
    mesh: Mesh | None = None,
) -> FitResult:
    """Fit each model's network to its target, all lanes at once (``vmap``), on the default device
    or split over the devices of ``mesh`` (:func:`cpgjax.sharding.batch_mesh`).

    ``models``: one :class:`FitModel` per target (from :func:`paper_model` or
    :func:`extended_model` of that target; all of one structure), and ``targets`` the matching
    gait cycles (objects with ``resample``, ``array``, ``name``, e.g. :class:`cpgjax.gait.GaitCycle`).
    ``progress(done, total)`` is called after each chunk of iterations. A lane whose loss turns
    non-finite stops there with status ``NON_FINITE``; the others are unaffected.
    """
    single = isinstance(models, FitModel)
    models = [models] if single else list(models)
    targets = [targets] if single or not isinstance(targets, Sequence) else list(targets)
    if len(models) != len(targets) or not models:
        raise ValueError(f"fit: {len(models)} models for {len(targets)} targets")
    joints = models[0].joints
    structure = jax.tree.structure(models[0].network)
    for m in models:
        if m.joints != joints or jax.tree.structure(m.network) != structure:
            raise ValueError(f"fit: models of one batch need one structure; {m.name!r} for {m.joints} differs")
    names = tuple(t.name for t in targets) if names is None else tuple(names)
    template = stack([m.network for m in models])
    y0 = jnp.asarray(np.stack([m.y0 for m in models]))
    periods = jnp.asarray([m.period for m in models])
    curves = [_curves(t, joints, config.samples) for t in targets]
    fallback = np.abs(np.asarray(y0)) + 1.0  # the state scale of a lane whose design has no cycle
    problems = stack([_problem(m, c, fallback[i]) for i, (m, c) in enumerate(zip(models, curves, strict=True))])
    # the design's state and period stand in for the start (the design's limit cycle, found
    # next): the optimiser's loop and the final check compile beside that search
    u = _start_variables(template, y0, periods, problems, config)
    with ThreadPoolExecutor(1) as pool:
        compiling = precompile(pool, _loss, u, template, problems, config, mesh)
        checking = _compile_aside(
            pool,
            _fit_errors,
            *_like(jax.eval_shape(_decode_batch, u, template, problems)),
            problems,
            config.samples,
            mesh,
        )
        # the loss is taken after transients: start from the design's own limit cycle
        start = _cycles(template, y0, periods, config, mesh)
        found = np.isfinite(np.asarray(start.period))
        scale = np.where(found[:, None, None], np.asarray(start.scale), fallback)
        problems = eqx.tree_at(lambda p: p.state_scale, problems, jnp.asarray(scale))
        design_rms, design_cycles, _ = jax.tree.map(np.asarray, _cycle_errors(start, problems))
        y = jnp.where(found[:, None, None], start.state, y0)
        u = _start_variables(template, y, jnp.where(found, start.period, periods), problems, config)
        u, history, iterations, plateau = minimise(_loss, u, template, problems, config, progress, mesh, compiling)
        net, y_fit, period = _decode_batch(u, template, problems)
        cycle = _cycles(net, y_fit, period, config, mesh)
        rms, cycles, multiplier = jax.tree.map(np.asarray, _cycle_errors(cycle, problems))
        cycle_period = np.asarray(cycle.period)
        checking.result()
        fit_mse = _fit_errors(net, y_fit, period, problems, config.samples, mesh)
    target_period = np.asarray(periods)
    status, reasons = _status(
        history, plateau, iterations, rms, design_rms, cycle_period, target_period, multiplier, config
    )
    harmonics = models[0].harmonics or (config.samples // 2,) * len(joints)
    fourier = np.stack([fourier_rms(c, harmonics) for c in curves])
    return FitResult(
        names=names,
        joints=joints,
        model=models[0].name,
        network=jax.tree.map(np.asarray, net),
        y0=np.asarray(y_fit),
        period=np.asarray(period),
        target_period=target_period,
        cycle_period=cycle_period,
        multiplier=multiplier,
        loss=history[:, -1],
        history=history,
        rms_deg=rms,
        fit_rms_deg=np.sqrt(np.asarray(fit_mse)),
        design_rms_deg=design_rms,
        iterations=iterations,
        status=status,
        cycles=cycles,
        design_cycles=design_cycles,
        fourier_rms_deg=fourier,
        harmonics=tuple(int(k) for k in harmonics),
        reasons=reasons,
    )


def _total(rms: np.ndarray) -> np.ndarray:
    """The RMS over all joints (equal weights, as in the loss) of per-joint RMS ``(B, J)``."""
    return np.sqrt(np.mean(rms**2, -1))


def _status(history, plateau, iterations, rms, design_rms, cycle_period, target_period, multiplier, config):
    """The :class:`FitStatus` of each lane and the reason for any that is not ``CONVERGED``."""
    fit_total, start_total = _total(rms), _total(design_rms)
    tail = max(1, config.chunks // 5)
    drop = history[:, -tail - 1] - history[:, -1]
    status, reasons = [], []
    for i in range(len(rms)):
        period_off = abs(cycle_period[i] / target_period[i] - 1)
        if not np.isfinite(history[i, -1]):
            code, why = (
                FitStatus.NON_FINITE,
                f"the loss or its gradient turned non-finite after {iterations[i]} iterations",
            )
        elif not np.isfinite(cycle_period[i]) or not np.all(np.isfinite(rms[i])):
            code, why = FitStatus.NO_STABLE_CYCLE, "no periodic cycle found from the fitted state"
        elif period_off >= config.period_tol:
            code = FitStatus.NO_STABLE_CYCLE
            why = (
                f"the steady-state period {cycle_period[i]:.4g} s is {100 * period_off:.1f} % off the target's"
                f" {target_period[i]:.4g} s (tolerance {100 * config.period_tol:g} %)"
            )
        elif not multiplier[i] < 1:
            code, why = (
                FitStatus.NO_STABLE_CYCLE,
                f"the cycle is unstable (Floquet multiplier {multiplier[i]:.4g} >= 1)",
            )
        elif np.isfinite(start_total[i]) and fit_total[i] > start_total[i] * (1 + config.worse_tol) + config.worse_tol:
            code = FitStatus.WORSE_THAN_START
            why = f"the fit's RMS {fit_total[i]:.4g} deg is above the harmonic-balance start's {start_total[i]:.4g} deg"
        elif not plateau[i]:
            code = FitStatus.NOT_CONVERGED
            why = (
                f"the loss still fell by {drop[i]:.3g} deg^2 ({100 * drop[i] / max(abs(history[i, -1]), 1e-30):.2g} %)"
                f" over the last fifth of the iterations (tolerance {100 * config.tol:g} % + {config.abs_tol:g})"
            )
        else:
            code, why = FitStatus.CONVERGED, ""
        status.append(code)
        reasons.append(why)
    return np.asarray(status, np.int32), tuple(reasons)


def transition(a, b, y0: ArrayLike, *, t_switch: float, ramp: float, t1: float, dt: float) -> tuple[Array, Array]:
    """A run whose parameters move from network ``a`` to network ``b`` (same structure): ``a``
    until ``t_switch`` s, then blended linearly over ``ramp`` s, ``b`` after. Returns the times
    and states ``(T,)``, ``(T, 2, n)`` of fixed-step RK4 with step ``dt`` from ``y0``: the
    transient of a change of gait (a new cadence, a new amplitude) while the CPG runs.
    """
    if jax.tree.structure(a) != jax.tree.structure(b):
        raise ValueError("transition: networks a and b must have the same structure")
    if not (dt > 0 and ramp >= 0 and t1 > t_switch >= 0):
        raise ValueError(f"transition: need dt > 0, ramp >= 0, t1 > t_switch >= 0; got {dt}, {ramp}, {t1}, {t_switch}")
    steps = int(round(t1 / dt))

    def step(y, i):
        t = i * dt
        w = jnp.clip((t - t_switch) / max(ramp, dt), 0.0, 1.0)
        net = jax.tree.map(lambda x, z: x + w * (z - x), a, b)
        y = network_step(net, t, y, dt)
        return y, y

    y0 = jnp.asarray(y0, float)
    _, ys = jax.jit(lambda y: jax.lax.scan(step, y, jnp.arange(steps)))(y0)
    return dt * jnp.arange(steps + 1), jnp.concatenate([y0[None], ys])
