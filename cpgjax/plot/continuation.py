"""Figures of ``cpgjax continuation``: the bifurcation diagram (amplitudes against the parameter,
with harmonic balance's prediction), the Floquet multipliers along the branch, and the 1:2 tongue."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from . import _save

_MARKERS = {"fold": ("o", "fold"), "period_doubling": ("s", "period doubling"), "torus": ("D", "torus")}


def _lanes(study):
    b = study.branch
    for lane in range(b["param"].shape[0]):
        n = int(b["count"][lane])
        yield lane, np.arange(n)


def bifurcation_diagram(study, path: Path) -> Path:
    """Each angle's half-range along the branch (solid where stable, dotted where not) against
    harmonic balance's prediction (grey dashed), with the located bifurcations."""
    b = study.branch
    names = study.names
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        for lane, idx in _lanes(study):
            p = b["param"][lane, idx]
            a = b["amplitude"][lane, idx, i]
            stable = b["stable"][lane, idx]
            ax.plot(p, np.where(stable, a, np.nan), "-", color="C0", lw=2, label="stable" if lane == 0 else None)
            ax.plot(p, np.where(stable, np.nan, a), ":", color="C3", lw=2, label="unstable" if lane == 0 else None)
            ax.plot(
                p, b["hb_amplitude"][lane, idx, i], "--", color="0.5", label="harmonic balance" if lane == 0 else None
            )
        for bif in study.bifurcations:
            marker, label = _MARKERS[bif.kind]
            ax.plot(
                bif.param, np.asarray(bif.amplitude).reshape(2, -1)[0, i], marker, color="k", mfc="none", label=label
            )
        ax.set(xlabel=study.param, ylabel=f"{names[i]} half-range (deg)", title=names[i])
    handles, labels = np.atleast_1d(axes)[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=False))
    np.atleast_1d(axes)[0].legend(unique.values(), unique.keys(), fontsize=8)
    fig.suptitle(f"Branch of the {study.network} CPG's cycle")
    return _save(fig, path)


def multipliers(study, path: Path) -> Path:
    """The largest nontrivial Floquet multiplier's modulus along the branch, and all multipliers
    in the complex plane with the unit circle."""
    b = study.branch
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for lane, idx in _lanes(study):
        ax.plot(b["param"][lane, idx], b["leading"][lane, idx], ".-", label=("increasing", "decreasing")[lane])
        m = b["multipliers"][lane, idx].reshape(-1)
        bx.plot(m.real, m.imag, ".", ms=3, alpha=0.6)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set(xlabel=study.param, ylabel="largest |multiplier|", yscale="log")
    ax.legend()
    t = np.linspace(0, 2 * np.pi, 200)
    bx.plot(np.cos(t), np.sin(t), "k-", lw=0.8)
    bx.set(xlabel="Re", ylabel="Im", aspect="equal", title="Floquet multipliers")
    return _save(fig, path)


def tongue(study, path: Path) -> Path:
    """The knee/hip rotation number of the brute-force grid, the rows' tongue boundaries (the
    nearest fold or torus point on each side of the start) and the fold curves through them."""
    t = study.tongue
    fig, ax = plt.subplots(figsize=(6.5, 5))
    gp, gq, rho = np.asarray(t["grid_p"]), np.asarray(t["grid_q"]), np.asarray(t["rho"])
    mesh = ax.pcolormesh(gp, gq, rho, shading="nearest", cmap="coolwarm", vmin=1.8, vmax=2.2)
    fig.colorbar(mesh, ax=ax, label="rotation number knee / hip")
    q = np.asarray(t["rows"])
    line = "" if t.get("fold_curves") else "-"
    ax.plot(t["lower"], q, f"k{line}o", ms=3, mfc="none", label="rows: lower edge")
    ax.plot(t["upper"], q, f"k{line}s", ms=3, mfc="none", label="rows: upper edge")
    for side, curve in (t.get("fold_curves") or {}).items():
        ax.plot(curve["first"], curve["second"], "k-", lw=1.2, label="fold curves" if side == "lower" else None)
    ax.set(xlabel=study.param, ylabel=t["second"], title=f"1:2 tongue (grid agreement {t['agreement_with_grid']:.0%})")
    ax.legend(fontsize=8)
    return _save(fig, path)


def figures(study, out: Path) -> list[Path]:
    out = Path(out)
    paths = [bifurcation_diagram(study, out / "bifurcation_diagram.png"), multipliers(study, out / "multipliers.png")]
    if study.tongue is not None:
        paths.append(tongue(study, out / "tongue.png"))
    return paths
