"""Built-in reference gaits: Winter's normative curves as Fourier series, and the paper's targets.

:func:`normative_gait` rebuilds Winter's group mean and SD curves (hip, knee, ankle; slow, natural
and fast cadence) from Fourier coefficients embedded in :mod:`cpgjax.gait._winter_fourier`. That
module is generated from the transcribed tables by this one::

    python -m cpgjax.gait.normative ../shared/data/winter1991 [--out FILE]

which fits every curve with the same number of harmonics, the smallest for which every curve is
reproduced within ``FIT_TOLERANCE_DEG`` at every sample, and writes the file deterministically (run
on the same data it reproduces the committed file byte for byte).

:func:`paper_targets` samples the target trajectories of Pina Filho & Dutra (eqs. 20-22 with
Table 2) over one hip cycle.
"""

from __future__ import annotations

import argparse
import hashlib
import math
from pathlib import Path

import numpy as np

from .loaders import (
    JOINTS,
    WINTER_CADENCE_STEPS_PER_MIN,
    GaitCycle,
    GaitDataError,
    load_winter,
    positive_number,
    uniform_percent,
)

__all__ = [
    "FIT_TOLERANCE_DEG",
    "fit_winter",
    "fourier_coefficients",
    "fourier_series",
    "main",
    "normative_gait",
    "paper_targets",
    "render_coefficients",
]

FIT_TOLERANCE_DEG = 0.05  # largest error of the embedded series at any of Winter's samples
DECIMALS = 9  # digits kept after the decimal point in the generated file
GENERATED = Path(__file__).with_name("_winter_fourier.py")
REGENERATE = "python -m cpgjax.gait.normative ../shared/data/winter1991"
SOURCE = "built-in: Winter 1991 (Fourier fit)"


# --- Fourier series -----------------------------------------------------------------------------


def fourier_coefficients(values, harmonics: int):
    """Fourier coefficients of one cycle sampled on the uniform grid ``percent = 100 * arange(M) / M``.

    Args:
        values: ``(M,)`` or ``(M, J)`` samples.
        harmonics: ``H``, at most ``M // 2``.

    Returns:
        ``(a0, a, b)``, with ``a0`` a float (or ``(J,)``) and ``a``, ``b`` of shape ``(H,)`` (or
        ``(H, J)``), such that :func:`fourier_series` gives
        ``a0 + sum_k a[k-1] cos(2 pi k p / 100) + b[k-1] sin(2 pi k p / 100)``. This is the
        least-squares fit with ``H`` harmonics (the truncated discrete Fourier transform); with
        ``H = M / 2`` for even ``M`` the Nyquist term has ``b = 0`` and the series interpolates the
        samples exactly.
    """
    values = np.asarray(values, dtype=float)
    if values.ndim not in (1, 2) or values.shape[0] < 1:
        raise ValueError(f"values must have shape (M,) or (M, J), got {values.shape}")
    m = values.shape[0]
    if isinstance(harmonics, bool) or not isinstance(harmonics, int | np.integer) or not 0 <= harmonics <= m // 2:
        raise ValueError(f"harmonics must be an integer in [0, M // 2] = [0, {m // 2}], got {harmonics!r}")
    c = np.fft.rfft(values, axis=0) / m
    k = np.arange(1, harmonics + 1)
    weight = np.where(2 * k == m, 1.0, 2.0).reshape((-1,) + (1,) * (values.ndim - 1))
    a = weight * c[1 : harmonics + 1].real
    b = np.where(weight == 1.0, 0.0, -weight * c[1 : harmonics + 1].imag)
    a0 = c[0].real
    return (float(a0) if values.ndim == 1 else a0), a, b


def fourier_series(a0, a, b, percent) -> np.ndarray:
    """``a0 + sum_k a[k-1] cos(2 pi k p / 100) + b[k-1] sin(2 pi k p / 100)`` at ``percent`` (shape ``(N,)``).

    ``a0`` is a scalar (or ``(J,)``), ``a`` and ``b`` ``(H,)`` (or ``(H, J)``); the result is ``(N,)``
    (or ``(N, J)``).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim not in (1, 2):
        raise ValueError(f"a and b must have the same shape (H,) or (H, J), got {a.shape} and {b.shape}")
    x = 2 * np.pi * np.asarray(percent, dtype=float) / 100.0
    kx = np.outer(x, np.arange(1, a.shape[0] + 1))
    return np.asarray(a0, dtype=float) + np.cos(kx) @ a + np.sin(kx) @ b


# --- fitting Winter's tables and writing the generated module -----------------------------------


def _round(x: float) -> float:
    return round(float(x), DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0


def fit_winter(path, tolerance: float = FIT_TOLERANCE_DEG) -> dict:
    """Fit Winter's mean and SD curves (all cadences and joints) with one common number of harmonics.

    ``path`` is the ``winter1991/`` folder. Returns a dict with ``harmonics`` (the smallest number
    for which every curve, with its coefficients rounded to ``DECIMALS`` digits as they are stored,
    is within ``tolerance`` degrees of every sample), ``max_error_deg``, ``coefficients``
    (``cadence -> joint -> "mean"/"sd" -> {"a0", "a", "b"}``, rounded) and ``sha256`` of the files.
    """
    path = Path(path)
    cycles = {c: load_winter(path, cadence=c) for c in WINTER_CADENCE_STEPS_PER_MIN}
    curves = {}
    for c, cycle in cycles.items():
        for j in JOINTS:
            curves[c, j, "mean"], curves[c, j, "sd"] = cycle.angles[j], cycle.sd[j]
    m = next(iter(cycles.values())).percent.size
    percent = uniform_percent(m)
    for cycle in cycles.values():
        if not np.array_equal(cycle.percent, percent):
            raise GaitDataError(f"{cycle.source}: expected the uniform grid 100 * arange({m}) / {m} percent")
    for harmonics in range(m // 2 + 1):
        fits, worst = {}, 0.0
        for key, values in curves.items():
            a0, a, b = fourier_coefficients(values, harmonics)
            fit = {"a0": _round(a0), "a": [_round(x) for x in a], "b": [_round(x) for x in b]}
            worst = max(worst, float(np.max(np.abs(fourier_series(fit["a0"], fit["a"], fit["b"], percent) - values))))
            fits[key] = fit
        if worst <= tolerance:
            break
    else:  # pragma: no cover - at M // 2 harmonics the series interpolates
        raise GaitDataError(f"{path}: no number of harmonics fits within {tolerance} deg")
    coefficients = {c: {j: {kind: fits[c, j, kind] for kind in ("mean", "sd")} for j in JOINTS} for c in cycles}
    files = [Path(cycle.source) for cycle in cycles.values()]
    sha256 = {file.name: hashlib.sha256(file.read_bytes()).hexdigest() for file in files}
    return {"harmonics": harmonics, "max_error_deg": worst, "coefficients": coefficients, "sha256": sha256, "m": m}


def _float_lines(values: list[float], indent: str, per_line: int = 5) -> list[str]:
    return [
        indent + " ".join(f"{x!r}," for x in values[i : i + per_line]) for i in range(0, len(values), per_line)
    ] or [indent.rstrip()]


def render_coefficients(fit: dict) -> str:
    """The text of ``_winter_fourier.py`` for a :func:`fit_winter` result (deterministic)."""
    h, m = fit["harmonics"], fit["m"]
    out = [
        f"# Generated by `{REGENERATE}`; do not edit by hand.",
        "#",
        "# Fourier coefficients of the group mean and the between-subject standard deviation of the",
        "# sagittal hip, knee and ankle angles (degrees; hip flexion, knee flexion and ankle dorsiflexion",
        "# positive) over one stride from heel strike, at slow, natural and fast cadence, from",
        "#     D. A. Winter, The Biomechanics and Motor Control of Human Gait, 2nd ed., University of",
        "#     Waterloo Press, 1991,",
        "# as transcribed in ../shared/data/winter1991/joint_angles_<cadence>_cadence.csv (data licence:",
        "# MIT, Copyright (c) 2020 Jonathan Camargo Leyva; see ../shared/data/winter1991/LICENSE).",
        "#",
        "# Each curve is f(p) = a0 + sum_{k=1..HARMONICS} a[k-1] cos(2 pi k p / 100) + b[k-1] sin(2 pi k p / 100),",
        f"# p in percent of the stride, least-squares fitted to the {m} samples p = 0, {100 / m:g}, ..., "
        f"{100 - 100 / m:g}",
        f"# (the 100 % row is the next heel strike); {h} harmonics is the fewest that keep every curve within",
        f"# {FIT_TOLERANCE_DEG} deg of every sample. Coefficients rounded to {DECIMALS} decimals.",
        '"""Winter 1991 normative joint angles as Fourier series (generated by :mod:`cpgjax.gait.normative`)."""',
        "",
        f"HARMONICS = {h}",
        f"MAX_ERROR_DEG = {fit['max_error_deg']:.4f}  # largest |f(p) - data| over all samples and curves",
        "SOURCE_SHA256 = {",
        *(f'    "{name}": "{digest}",' for name, digest in fit["sha256"].items()),
        "}",
        "",
        "# fmt: off",
        "COEFFICIENTS = {",
    ]
    for cadence, joints in fit["coefficients"].items():
        out.append(f'    "{cadence}": {{')
        for joint, kinds in joints.items():
            out.append(f'        "{joint}": {{')
            for kind, c in kinds.items():
                out.append(f'            "{kind}": {{')
                out.append(f'                "a0": {c["a0"]!r},')
                for name in ("a", "b"):
                    out.append(f'                "{name}": [')
                    out.extend(_float_lines(c[name], " " * 20))
                    out.append("                ],")
                out.append("            },")
            out.append("        },")
        out.append("    },")
    out += ["}", "# fmt: on", ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """``python -m cpgjax.gait.normative PATH_TO_winter1991 [--out FILE]``: rewrite ``_winter_fourier.py``."""
    parser = argparse.ArgumentParser(
        prog="python -m cpgjax.gait.normative",
        description="Fit Fourier series to Winter's 1991 joint-angle tables and write cpgjax/gait/_winter_fourier.py.",
    )
    parser.add_argument("winter_dir", type=Path, help="the winter1991/ folder of joint_angles_<cadence>_cadence.csv")
    parser.add_argument("--out", type=Path, default=GENERATED, help=f"output file (default: {GENERATED})")
    args = parser.parse_args(argv)
    fit = fit_winter(args.winter_dir)
    args.out.write_text(render_coefficients(fit), encoding="utf-8", newline="\n")
    print(f"wrote {args.out}: {fit['harmonics']} harmonics, max error {fit['max_error_deg']:.4f} deg")
    return 0


# --- the built-in references --------------------------------------------------------------------


def normative_gait(cadence: str = "natural", n: int = 100) -> GaitCycle:
    """Winter's normative gait at ``cadence`` (``"slow"``, ``"natural"``, ``"fast"``) on ``n`` points.

    Mean and SD of the hip, knee and ankle angles in degrees (hip and knee flexion, ankle
    dorsiflexion positive) on ``percent = 100 * arange(n) / n``, from the embedded Fourier series
    (within ``FIT_TOLERANCE_DEG`` of Winter's samples at 0, 2, ..., 98 %); ``period_s = 120 /
    WINTER_CADENCE_STEPS_PER_MIN[cadence]``.

    Source: D. A. Winter, *The Biomechanics and Motor Control of Human Gait*, 2nd ed., 1991.
    """
    from . import _winter_fourier as wf  # imported here so that a broken file can still be regenerated

    if cadence not in WINTER_CADENCE_STEPS_PER_MIN:
        raise GaitDataError(
            f"normative_gait: cadence must be one of {', '.join(map(repr, WINTER_CADENCE_STEPS_PER_MIN))}, "
            f"got {cadence!r}"
        )
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"normative_gait: n must be a positive integer, got {n!r}")
    percent = uniform_percent(int(n))
    table = wf.COEFFICIENTS[cadence]

    def curve(c: dict) -> np.ndarray:
        return fourier_series(c["a0"], c["a"], c["b"], percent)

    return GaitCycle(
        name=f"normative_{cadence}",
        percent=percent,
        angles={j: curve(table[j]["mean"]) for j in JOINTS},
        sd={j: curve(table[j]["sd"]) for j in JOINTS},
        period_s=120.0 / WINTER_CADENCE_STEPS_PER_MIN[cadence],
        source=SOURCE,
        meta={
            "cadence": cadence,
            "cadence_steps_per_min": WINTER_CADENCE_STEPS_PER_MIN[cadence],
            "harmonics": wf.HARMONICS,
            "max_error_deg": wf.MAX_ERROR_DEG,
        },
    )


def paper_targets(omega: float = 1.0, n: int = 128, table_2: dict | None = None) -> GaitCycle:
    """The target trajectories of Pina Filho & Dutra (eqs. 20-22 with Table 2) over one hip cycle.

    ``cpgjax.design.target_trajectory(cpgjax.presets.paper_cpg_spec(omega), t)`` at
    ``t = 2 pi / omega * arange(n) / n`` s, in degrees; joints ``theta3`` (knee), ``theta9`` (hip)
    and ``theta12`` (other knee), ``period_s = 2 pi / omega``. 0 % is ``omega t = 0``, where the
    hip ``theta9 = 50 cos(omega t)`` is most flexed. ``table_2``: another table of Table 2's
    layout (synthetic targets); the default is the paper's. Imports JAX (through
    :mod:`cpgjax.design`).
    """
    from ..design import target_trajectory
    from ..presets import TABLE_2, paper_cpg_spec

    if positive_number(omega) is None:
        raise ValueError(f"paper_targets: omega must be a positive frequency in rad/s, got {omega!r}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"paper_targets: n must be a positive integer, got {n!r}")
    spec = paper_cpg_spec(float(omega), table_2=TABLE_2 if table_2 is None else table_2)
    period = 2 * math.pi / float(omega)
    t = period * np.arange(int(n)) / int(n)
    theta = np.asarray(target_trajectory(spec, t), dtype=float)  # (n, 3) degrees
    return GaitCycle(
        name="paper_table2",
        percent=uniform_percent(int(n)),
        angles={name: theta[:, i] for i, name in enumerate(spec.negative.names)},
        sd=None,
        period_s=period,
        source="built-in: Pina Filho & Dutra, eqs. 20-22 with Table 2",
        meta={"omega_rad_s": float(omega), "unit_in_source": spec.negative.unit}
        | ({} if table_2 is None else {"table_2": table_2}),
    )


if __name__ == "__main__":
    raise SystemExit(main())
