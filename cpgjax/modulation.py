"""A speed-modulated CPG: one network whose parameters are polynomials in walking speed.

Gait modulation (Pina Filho & Dutra's point that the CPG's parameters change the gait) made
quantitative: every fitted variable of :mod:`cpgjax.fit` (the logarithms of eps, p, delta, q and
Omega, the offsets, the couplings, the switch phase and the period) is a polynomial of degree
``D`` (1 or 2) in the normalised speed ``x = (v - center) / half_range`` of the training speeds::

    u(v) = sum_d c_d x^d,        network(v), period(v) = decode(u(v))

and the coefficients ``c_d`` are fitted jointly over one subject's speeds, the loss of
:mod:`cpgjax.fit` summed over them (each speed its own phase alignment, its own free state
``y0_s`` on its cycle, the same periodicity and period penalties). :meth:`SpeedModulated.network_at`
gives the ordinary network, a start state and the period at any speed, as
:func:`cpgjax.design.retune` users expect: interpolation between the fitted speeds,
extrapolation beyond them.

Scored leave-one-speed-out (:func:`leave_one_speed_out`): the model fitted on all of a subject's
speeds but one predicts the left-out speed's curves (its steady-state cycle, found by shooting
after ``settle_periods``, phase-aligned as :func:`cpgjax.fit.aligned_errors` aligns). The baseline
to beat is :func:`fourier_interpolation`: each Fourier coefficient of the training curves, up to
the model's harmonics per joint (:attr:`cpgjax.fit.FitModel.harmonics`), fitted by a
least-squares polynomial of the same degree in speed and evaluated at the left-out speed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from . import fit as F
from .sharding import stack

__all__ = [
    "SpeedFit",
    "SpeedModulated",
    "fit_across_speed",
    "fourier_interpolation",
    "leave_one_speed_out",
    "polynomial_fit",
]


class SpeedModulated(eqx.Module):
    """A network whose fitted variables are polynomials in walking speed (m/s).

    ``coefficients``: per variable of :mod:`cpgjax.fit`'s parametrisation (``eps0``,
    ``offset1``, ``switch_phase``, ``log_period``, ...), ``(degree + 1, ...)`` coefficients of
    powers of the normalised speed ``(v - center) / half_range``; ``y0``: the same for the start
    state in the cycle's scale (a state near the cycle at phase zero, from which the limit cycle is
    settled); ``template``: the network whose static structure the parameters fill; ``problem``:
    the scales of the variables (one for all speeds); ``readout`` ``(J, n)`` and ``joints`` as
    in :class:`cpgjax.fit.FitModel`.
    """

    coefficients: dict
    y0: Array
    template: eqx.Module
    problem: eqx.Module
    center: Array
    half_range: Array
    joints: tuple[str, ...] = eqx.field(static=True)

    @property
    def degree(self) -> int:
        return int(self.y0.shape[0]) - 1

    @property
    def readout(self) -> Array:
        return self.problem.readout

    def variables_at(self, speed: ArrayLike) -> dict:
        """The order-one variables of :mod:`cpgjax.fit` at ``speed`` (m/s, a scalar)."""
        x = (jnp.asarray(speed) - self.center) / self.half_range
        return _evaluate(self.coefficients, x) | {"y0": _evaluate({"y0": self.y0}, x)["y0"]}

    def network_at(self, speed: ArrayLike):
        """The network at ``speed`` (m/s), a start state ``(2, n)`` near its cycle and the period
        (s): ``(network, y0, period)``. jit- and vmap-safe in ``speed``."""
        return F._decode(self.variables_at(speed), self.template, self.problem)


def _evaluate(coefficients: dict, x: Array) -> dict:
    """Each polynomial of ``coefficients`` (leading axis: powers 0..D) at the scalar ``x``."""

    def one(c):
        powers = x ** jnp.arange(c.shape[0], dtype=c.dtype)
        return jnp.tensordot(powers, c, axes=1)

    return {k: one(c) for k, c in coefficients.items()}


def polynomial_fit(x: np.ndarray, values: np.ndarray, degree: int, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares polynomial of ``degree`` in ``x`` ``(S,)`` through ``values``
    ``(S, ...)``: coefficients ``(degree + 1, ...)`` of powers 0..degree (real or complex)."""
    x = np.asarray(x, float)
    values = np.asarray(values)
    w = np.ones_like(x) if weights is None else np.asarray(weights, float)
    used = w > 0
    if used.sum() < degree + 1:
        raise ValueError(f"polynomial_fit: degree {degree} needs {degree + 1} weighted points, got {int(used.sum())}")
    basis = x[used, None] ** np.arange(degree + 1)[None, :] * np.sqrt(w[used])[:, None]
    flat = values[used].reshape(int(used.sum()), -1) * np.sqrt(w[used])[:, None]
    coef, *_ = np.linalg.lstsq(basis, flat, rcond=None)
    return coef.reshape((degree + 1,) + values.shape[1:])


def fourier_interpolation(
    curves: np.ndarray, speeds: Sequence[float], left_out: int, harmonics: Sequence[int], degree: int = 1
) -> np.ndarray:
    """The baseline to beat: the left-out speed's cycle predicted from the others' Fourier
    coefficients.

    ``curves`` ``(S, M, J)``: one uniformly sampled cycle per speed (deg); ``speeds`` ``(S,)``
    m/s; ``left_out``: the index of the speed to predict (its curve is not used). Per joint
    ``j``, the mean and the first ``harmonics[j]`` complex Fourier coefficients of the other
    speeds are fitted by a least-squares polynomial of ``degree`` in speed (a line through three
    speeds for ``degree=1``) and evaluated at the left-out speed; higher harmonics are dropped,
    as :func:`cpgjax.fit.fourier_truncation` drops them. Returns the predicted cycle ``(M, J)``.
    Exact for curves whose coefficients are polynomials of ``degree`` in speed.
    """
    curves = np.asarray(curves, float)
    speeds = np.asarray(speeds, float)
    if curves.ndim != 3 or speeds.shape != (curves.shape[0],):
        raise ValueError(f"fourier_interpolation: curves (S, M, J) and speeds (S,), got {curves.shape}, {speeds.shape}")
    if not 0 <= left_out < speeds.size:
        raise ValueError(f"fourier_interpolation: left_out={left_out} is not one of the {speeds.size} speeds")
    if len(harmonics) != curves.shape[2]:
        raise ValueError(f"fourier_interpolation: one harmonic count per joint ({curves.shape[2]}), got {harmonics}")
    train = np.arange(speeds.size) != left_out
    m = curves.shape[1]
    spectra = np.fft.rfft(curves, axis=1)  # (S, K, J)
    coef = polynomial_fit(speeds[train], spectra[train], degree)
    predicted = np.tensordot(speeds[left_out] ** np.arange(degree + 1), coef, axes=1)  # (K, J)
    k = np.arange(predicted.shape[0])[:, None]
    predicted = np.where(k <= np.asarray(harmonics)[None, :], predicted, 0.0)
    return np.fft.irfft(predicted, m, axis=0)


@dataclasses.dataclass(frozen=True)
class SpeedFit:
    """One speed-modulated fit of one subject (:func:`fit_across_speed`).

    ``model``: the fitted :class:`SpeedModulated`; ``names``, ``speeds`` ``(S,)``: the cycles
    and their speeds (m/s); ``trained`` ``(S,)``: which speeds it was fitted on (the others were
    left out); ``rms_deg`` ``(S, J)``: the phase-aligned RMS of the steady-state cycle of
    ``network_at(speed)`` against each speed's cycle (in-sample where ``trained``, out-of-sample
    elsewhere); ``cycles`` ``(S, M, J)``: those cycles, aligned to the targets; ``cycle_period``,
    ``multiplier`` ``(S,)``: their periods (s) and leading Floquet multipliers; ``reasons``
    ``(S,)``: why a speed has no usable cycle (``""`` where it has one); ``loss``: the final
    joint loss (NaN where it turned non-finite); ``start_rms_deg`` ``(S, J)``: the same RMS for the
    start (the per-speed harmonic-balance designs regressed on speed); ``harmonics``: per joint,
    the model's Fourier size (:attr:`cpgjax.fit.FitModel.harmonics`).
    """

    subject: str
    names: tuple[str, ...]
    speeds: np.ndarray
    trained: np.ndarray
    joints: tuple[str, ...]
    model: SpeedModulated
    rms_deg: np.ndarray
    start_rms_deg: np.ndarray
    cycles: np.ndarray
    cycle_period: np.ndarray
    multiplier: np.ndarray
    loss: float
    reasons: tuple[str, ...]
    harmonics: tuple[int, ...]

    def network_at(self, speed: float):
        """The ordinary network, start state and period at ``speed`` (m/s)."""
        return self.model.network_at(speed)


class _Lane(eqx.Module):
    """One joint fit's constants: its speeds' problems (stacked, ``(S, ...)``), normalised
    speeds, target periods and weights (0 for a left-out speed)."""

    problems: eqx.Module
    x: Array
    period: Array
    weight: Array


def _lane_loss(u: dict, template, lane: _Lane, config: F.FitConfig) -> Array:
    """The loss of :mod:`cpgjax.fit` summed over the lane's speeds (weighted), each speed's
    variables the polynomials of ``u["coef"]`` at its speed, its state ``u["y0"][s]`` free."""

    def one(x, y0, problem, period_target):
        u_s = _evaluate(u["coef"], x) | {"y0": y0}
        net, y, period = F._decode(u_s, template, problem)
        mse, end = F._orbit_errors(net, y, period, problem, config.samples, config.unroll, config.remat)
        periodic = jnp.mean(((end - y) / problem.state_scale) ** 2)
        return (
            jnp.sum(problem.weights * mse)
            + config.period_weight * (period / period_target - 1) ** 2
            + config.periodicity_weight * periodic
        )

    losses = jax.vmap(one)(lane.x, u["y0"], lane.problems, lane.period)
    return jnp.sum(lane.weight * losses) / jnp.sum(lane.weight)


def _check_speeds(subject: str, cycles: Sequence, degree: int) -> np.ndarray:
    speeds = []
    for c in cycles:
        v = c.meta.get("speed_mps") if c.meta else None
        if v is None or not np.isfinite(float(v)) or float(v) <= 0:
            raise ValueError(
                f"speed modulation: cycle {c.name!r} of subject {subject!r} has no walking speed"
                f" (meta['speed_mps'] = {v!r}); Fukuchi data need speeds_unverified.csv beside the files"
            )
        speeds.append(float(v))
    speeds = np.asarray(speeds)
    if speeds.size < 3:
        raise ValueError(
            f"speed modulation: subject {subject!r} has {speeds.size} speed(s) {speeds.tolist()};"
            " leave-one-speed-out needs at least 3"
        )
    if np.unique(speeds).size != speeds.size:
        raise ValueError(f"speed modulation: subject {subject!r} has repeated speeds {speeds.tolist()}")
    if degree not in (0, 1, 2) or degree > speeds.size - 2:
        raise ValueError(
            f"speed modulation: degree must be 0, 1 or 2 and at most the training speeds minus one"
            f" ({speeds.size - 2} for subject {subject!r}), got {degree}"
        )
    return speeds


def _starts(cycles: Sequence, joints, model: str, config: F.FitConfig) -> list[dict | None]:
    """Per cycle, its harmonic-balance design and the design's limit cycle (None where the
    design has no real solution)."""
    designs = []
    for c in cycles:
        try:
            build = F.MODELS[model] if isinstance(model, str) else model
            designs.append(build(c, joints, samples=config.samples))
        except ValueError:
            designs.append(None)
    kept = [d for d in designs if d is not None]
    if not kept:
        return [None] * len(cycles)
    start = F._cycles(
        stack([d.network for d in kept]),
        jnp.asarray(np.stack([d.y0 for d in kept])),
        jnp.asarray([d.period for d in kept]),
        config,
        None,
    )
    out, i = [], 0
    for d in designs:
        if d is None:
            out.append(None)
            continue
        found = bool(np.isfinite(np.asarray(start.period[i])))
        out.append(
            {
                "model": d,
                "y0": np.asarray(start.state[i]) if found else d.y0,
                "period": float(start.period[i]) if found else d.period,
                "scale": np.asarray(start.scale[i]) if found else np.abs(d.y0) + 1.0,
            }
        )
        i += 1
    return out


def _lane(subject, cycles, speeds, starts, trained, joints, degree, config):
    """The start variables, template and constants of one joint fit (``trained``: the speeds it
    fits), or a reason why it cannot start."""
    usable = [i for i in range(len(cycles)) if trained[i] and starts[i] is not None]
    if not usable:
        return None, f"subject {subject!r}: no training speed has a harmonic-balance design"
    v = speeds[trained]
    center, half = float(np.mean(v)), float(max(np.ptp(v) / 2, 1e-6))
    x = (speeds - center) / half
    ref = min(usable, key=lambda i: abs(x[i]))
    model = starts[ref]["model"]
    scale = np.mean([starts[i]["scale"] for i in usable], axis=0)
    problems = [F._problem(model, F._curves(c, joints, config.samples), scale) for c in cycles]
    reference = problems[ref]
    # one set of scales for every speed: the reference design's couplings and period
    problems = [
        dataclasses.replace(
            p, period=reference.period, coupling_scale=reference.coupling_scale, coupling_mask=reference.coupling_mask
        )
        for p in problems
    ]
    encoded = {
        i: F._encode(
            starts[i]["model"].network, jnp.asarray(starts[i]["y0"]), jnp.asarray(starts[i]["period"]), reference
        )
        for i in usable
    }
    d = min(degree, len(usable) - 1)
    coef = {}
    for key in encoded[ref]:
        if key == "y0":
            continue
        values = np.stack([np.asarray(encoded[i][key]) for i in usable])
        c = polynomial_fit(x[usable], values, d)
        coef[key] = jnp.asarray(np.concatenate([c, np.zeros((degree - d,) + c.shape[1:])]), jnp.float32)
    y0 = []
    for i in range(len(cycles)):
        near = min(usable, key=lambda k: abs(x[k] - x[i]))
        y0.append(np.asarray(encoded[i if i in usable else near]["y0"]))
    # a left-out speed's slot is a copy of the nearest training speed with weight 0: its orbit
    # stays finite (an extrapolated network could diverge and turn the gradient NaN)
    slot = [
        i if trained[i] else min(np.flatnonzero(trained), key=lambda k: abs(x[k] - x[i])) for i in range(len(cycles))
    ]
    lane = _Lane(
        problems=stack([problems[s] for s in slot]),
        x=jnp.asarray(x[slot], jnp.float32),
        period=jnp.asarray([F._target_period(cycles[s]) for s in slot], jnp.float32),
        weight=jnp.asarray(trained.astype(float), jnp.float32),
    )
    states = jnp.asarray(np.stack([y0[s] for s in slot]), jnp.float32)
    u = {"coef": coef, "y0": states}
    # the fallback start: the reference design at every speed (finite where the regressed
    # designs extrapolate to a network without a cycle at some training speed)
    constant = {k: jnp.zeros_like(c).at[0].set(jnp.asarray(encoded[ref][k], jnp.float32)) for k, c in coef.items()}
    ref_state = jnp.broadcast_to(jnp.asarray(encoded[ref]["y0"], jnp.float32), states.shape)
    return {
        "u": u,
        "constant": {"coef": constant, "y0": ref_state},
        "template": model.network,
        "lane": lane,
        "reference": reference,
        "model": model,
        "center": center,
        "half": half,
        "x": x,
        "problems": problems,
    }, ""


def _fit_lanes(requests, model: str, joints, degree: int, config, progress) -> list[SpeedFit]:
    """Fit every request ``(subject, cycles, trained)`` as one vmapped batch."""
    if config.segments != 1:
        raise ValueError(
            f"speed modulation shoots each speed's period whole: FitConfig.segments must be 1, got {config.segments}"
        )
    starts_by_subject = {}
    for subject, cycles, _ in requests:
        if subject not in starts_by_subject:
            starts_by_subject[subject] = _starts(cycles, joints, model, config)
    lanes, failed = [], {}
    for k, (subject, cycles, trained) in enumerate(requests):
        speeds = _check_speeds(subject, cycles, degree)
        lane, why = _lane(subject, cycles, speeds, starts_by_subject[subject], trained, joints, degree, config)
        if lane is None:
            failed[k] = why
        else:
            lanes.append((k, speeds, lane))
    results: list = [None] * len(requests)
    if lanes:
        template = stack([lane["template"] for _, _, lane in lanes])
        problems = stack([lane["lane"] for _, _, lane in lanes])
        u = _choose_start(
            stack([lane["u"] for _, _, lane in lanes]),
            stack([lane["constant"] for _, _, lane in lanes]),
            template,
            problems,
            config,
        )
        for i, (_, _, lane) in enumerate(lanes):
            lane["u"] = jax.tree.map(lambda a, i=i: a[i], u)
        start_models = [_model(lane, lane["u"]) for _, _, lane in lanes]
        u, history, _, _ = F.minimise(_lane_loss, u, template, problems, config, progress)
        fitted = [_model(lane, jax.tree.map(lambda a, i=i: a[i], u)) for i, (_, _, lane) in enumerate(lanes)]
        scored = _score(
            [*fitted, *start_models], [(k, speeds, lane) for k, speeds, lane in lanes] * 2, requests, config
        )
        n = len(lanes)
        for i, (k, speeds, lane) in enumerate(lanes):
            subject, cycles, trained = requests[k]
            rms, cycles_aligned, period, mult, reasons = scored[i]
            results[k] = SpeedFit(
                subject=subject,
                names=tuple(c.name for c in cycles),
                speeds=speeds,
                trained=np.asarray(trained),
                joints=tuple(joints),
                model=fitted[i],
                rms_deg=rms,
                start_rms_deg=scored[n + i][0],
                cycles=cycles_aligned,
                cycle_period=period,
                multiplier=mult,
                loss=float(history[i, -1]),
                reasons=reasons,
                harmonics=tuple(lane["model"].harmonics),
            )
    for k, why in failed.items():
        subject, cycles, trained = requests[k]
        s, j = len(cycles), len(joints)
        results[k] = SpeedFit(
            subject, tuple(c.name for c in cycles), _check_speeds(subject, cycles, degree), np.asarray(trained),
            tuple(joints), None, np.full((s, j), np.nan), np.full((s, j), np.nan),
            np.full((s, config.samples, j), np.nan), np.full(s, np.nan), np.full(s, np.nan), float("nan"),
            (why,) * s, (),
        )  # fmt: skip
    return results


@eqx.filter_jit
def _start_losses(u, template, problems, config: F.FitConfig) -> Array:
    return jax.vmap(lambda u, t, p: _lane_loss(u, t, p, config))(u, template, problems)


def _choose_start(regressed, constant, template, problems, config: F.FitConfig):
    """Per lane, the regressed start where its loss is finite and lower, the constant one else."""
    a = np.asarray(_start_losses(regressed, template, problems, config))
    b = np.asarray(_start_losses(constant, template, problems, config))
    use = jnp.asarray(np.isfinite(a) & ~(a > b))
    return jax.tree.map(lambda x, y: jnp.where(use.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), regressed, constant)


def _model(lane: dict, u: dict) -> SpeedModulated:
    """The :class:`SpeedModulated` of a lane's variables: its coefficients, and its speeds'
    fitted states regressed on speed (weighted to the training speeds)."""
    lane_c = lane["lane"]
    weight = np.asarray(lane_c.weight)
    degree = int(next(iter(u["coef"].values())).shape[0]) - 1
    y0 = polynomial_fit(np.asarray(lane_c.x), np.asarray(u["y0"]), min(degree, int(weight.sum()) - 1), weight)
    y0 = np.concatenate([y0, np.zeros((degree + 1 - y0.shape[0],) + y0.shape[1:])])
    return SpeedModulated(
        coefficients=dict(u["coef"]),
        y0=jnp.asarray(y0, jnp.float32),
        template=lane["template"],
        problem=lane["reference"],
        center=jnp.asarray(lane["center"], jnp.float32),
        half_range=jnp.asarray(lane["half"], jnp.float32),
        joints=tuple(lane["model"].joints),
    )


def _score(models, lanes, requests, config):
    """Per model, the steady-state cycle of ``network_at`` each of its subject's speeds against
    that speed's cycle: RMS ``(S, J)``, aligned cycles, periods, multipliers, reasons."""
    nets, y0s, periods, problems, where = [], [], [], [], []
    for m, (k, speeds, lane) in zip(models, lanes, strict=True):
        for s, v in enumerate(speeds):
            net, y0, period = m.network_at(jnp.float32(v))
            nets.append(net)
            y0s.append(y0)
            periods.append(period)
            problems.append(lane["problems"][s])
            where.append((k, s))
    cycle = F._cycles(stack(nets), jnp.stack(y0s), jnp.stack(periods), config, None)
    rms, aligned, multiplier = jax.tree.map(np.asarray, F._cycle_errors(cycle, stack(problems)))
    cycle_period = np.asarray(cycle.period)
    out, i = [], 0
    for _, (k, speeds, _) in zip(models, lanes, strict=True):
        s = len(speeds)
        reasons = []
        for a in range(i, i + s):
            target = F._target_period(requests[k][1][a - i])
            if not np.isfinite(cycle_period[a]) or not np.all(np.isfinite(rms[a])):
                reasons.append("no periodic cycle found from network_at(speed)")
            elif abs(cycle_period[a] / target - 1) >= config.period_tol:
                reasons.append(f"the steady-state period {cycle_period[a]:.4g} s is off the target's {target:.4g} s")
            elif not multiplier[a] < 1:
                reasons.append(f"the cycle is unstable (Floquet multiplier {multiplier[a]:.4g} >= 1)")
            else:
                reasons.append("")
        bad = np.asarray([r != "" for r in reasons])
        r = np.where(bad[:, None], np.nan, rms[i : i + s])
        out.append((r, aligned[i : i + s], cycle_period[i : i + s], multiplier[i : i + s], tuple(reasons)))
        i += s
    return out


def fit_across_speed(
    cycles: Sequence,
    *,
    joints: Sequence[str] = ("hip", "knee"),
    model: str | Callable[..., F.FitModel] = "paper",
    degree: int = 1,
    left_out: int | None = None,
    config: F.FitConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SpeedFit:
    """Fit one speed-modulated network to one subject's ``cycles`` (at least 3, each with
    ``meta["speed_mps"]``, as :func:`cpgjax.gait.load_fukuchi` gives), jointly over their
    speeds, leaving out the speed of index ``left_out`` (None: fit them all).

    The start is each speed's harmonic-balance design (``model``: ``"paper"`` or
    ``"extended"``, :data:`cpgjax.fit.MODELS`, or a builder ``model(cycle, joints, samples=)``
    returning a :class:`cpgjax.fit.FitModel`) on its own limit cycle, each variable regressed
    on speed (speeds whose design fails are fitted but do not enter the start). Adam runs
    ``config.steps`` iterations of the summed loss. Raises ``ValueError`` naming the subject or
    cycle for cycles without a speed, fewer than 3 speeds, repeated speeds, or a degree the
    training speeds cannot determine."""
    config = F.FitConfig() if config is None else config
    cycles = list(cycles)
    subject = str((cycles[0].meta or {}).get("subject") or cycles[0].name) if cycles else "?"
    trained = np.ones(len(cycles), bool)
    if left_out is not None:
        if not 0 <= left_out < len(cycles):
            raise ValueError(f"fit_across_speed: left_out={left_out} is not one of the {len(cycles)} cycles")
        trained[left_out] = False
    _check_speeds(subject, cycles, degree)
    return _fit_lanes([(subject, cycles, trained)], model, tuple(joints), degree, config, progress)[0]


def leave_one_speed_out(
    subjects: dict[str, Sequence],
    *,
    joints: Sequence[str] = ("hip", "knee"),
    model: str = "paper",
    degree: int = 1,
    config: F.FitConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict[str, SpeedFit], list[dict]]:
    """Per subject (``{subject: cycles}``), the fit on all its speeds and one fit per left-out
    speed, all in one vmapped batch. Returns the all-speeds fits by subject and one row per
    (subject, left-out speed, joint)::

        {"subject", "left_out", "speed_mps", "kind": "interpolation" | "extrapolation", "joint",
         "modulated_rms_deg" (out-of-sample), "modulated_all_speeds_rms_deg" (in-sample),
         "fourier_interpolation_rms_deg" (out-of-sample, the baseline),
         "fourier_truncation_rms_deg" (in-sample: the K-harmonic truncation of the curve itself),
         "harmonics", "reason"}

    Phase-aligned RMS in degrees (:func:`cpgjax.fit.aligned_errors`, one shift for all joints);
    a left-out speed with no usable cycle has NaN and its ``reason``."""
    config = F.FitConfig() if config is None else config
    requests = []
    for subject, cycles in subjects.items():
        cycles = sorted(cycles, key=lambda c: float((c.meta or {}).get("speed_mps") or 0.0))
        _check_speeds(subject, cycles, degree)
        requests.append((subject, cycles, np.ones(len(cycles), bool)))
        for s in range(len(cycles)):
            trained = np.ones(len(cycles), bool)
            trained[s] = False
            requests.append((subject, cycles, trained))
    fits = _fit_lanes(requests, model, tuple(joints), degree, config, progress)
    full = {}
    rows = []
    for (subject, cycles, trained), result in zip(requests, fits, strict=True):
        if trained.all():
            full[subject] = result
            continue
        s = int(np.flatnonzero(~trained)[0])
        curves = np.stack([F._curves(c, joints, config.samples) for c in cycles])
        harmonics = result.harmonics or full[subject].harmonics or (config.samples // 2,) * len(joints)
        predicted = fourier_interpolation(curves, result.speeds, s, harmonics, degree)
        mse, _ = F.aligned_errors(jnp.asarray(predicted, jnp.float32), jnp.asarray(curves[s], jnp.float32))
        fourier = np.sqrt(np.asarray(mse, float))
        truncation = F.fourier_rms(curves[s], harmonics)
        kind = "interpolation" if 0 < s < len(cycles) - 1 else "extrapolation"
        for j, joint in enumerate(joints):
            rows.append(
                {
                    "subject": subject,
                    "left_out": result.names[s],
                    "speed_mps": float(result.speeds[s]),
                    "kind": kind,
                    "joint": joint,
                    "modulated_rms_deg": float(result.rms_deg[s, j]),
                    "modulated_all_speeds_rms_deg": float(full[subject].rms_deg[s, j]),
                    "fourier_interpolation_rms_deg": float(fourier[j]),
                    "fourier_truncation_rms_deg": float(truncation[j]),
                    "harmonics": int(harmonics[j]),
                    "reason": result.reasons[s],
                }
            )
    return full, rows
