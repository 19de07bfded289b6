"""Figures of ``cpgjax search``."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from . import _save


def figures(result, out: Path) -> list[Path]:
    """``cpgjax search``: the convergence of every search (best and mean score per generation; the
    other restarts' mean score thin), and the held-out fall rates of the initial and the final
    mean with their Wilson intervals (each restart's final mean as a dot)."""
    runs = result.runs
    fig, (ax, ax_fall) = plt.subplots(1, 2, figsize=(13, 4.2))
    for name, run in runs.items():
        gen = [row["generation"] for row in run["history"]]
        (line,) = ax.plot(gen, [row["best_score"] for row in run["history"]], "o-", label=f"{name} best")
        ax.plot(gen, [row["mean_score"] for row in run["history"]], "--", color=line.get_color(), label=f"{name} mean")
        for r, history in enumerate(run["histories"]):
            if r != run["chosen_restart"]:
                ax.plot(
                    [row["generation"] for row in history],
                    [row["mean_score"] for row in history],
                    ":",
                    lw=0.8,
                    color=line.get_color(),
                )
    ax.set(xlabel="generation", ylabel="score (duration / horizon - tracking error)", title="CMA-ES convergence")
    ax.legend(fontsize=7)
    names = list(runs)
    x = np.arange(len(names))
    for shift, which in ((-0.2, "initial"), (0.2, "final")):
        rate = np.asarray([runs[n]["held_out"][which]["fall_rate"] for n in names])
        interval = np.asarray([runs[n]["held_out"][which]["fall_rate_wilson95"] for n in names])
        err = np.abs(interval.T - rate)
        ax_fall.bar(x + shift, rate, width=0.4, yerr=err, capsize=3, label=f"{which} mean")
    for i, n in enumerate(names):
        rates = [one["fall_rate"] for one in runs[n]["held_out"]["restarts"]]
        if len(rates) > 1:
            ax_fall.plot(np.full(len(rates), i + 0.2), rates, "k.", label="each restart" if i == 0 else None)
    ax_fall.set_xticks(x, names, rotation=30, ha="right")
    ax_fall.set(ylabel="held-out fall rate (Wilson 95 %)", ylim=(0, 1), title="Held-out scenarios")
    ax_fall.legend()
    return [_save(fig, out / "search.png")]
