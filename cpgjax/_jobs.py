"""What the ``cpgjax`` jobs share: the machine record of ``summary.json`` and the run wrapper."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import jax

from . import __version__


def machine_info() -> dict:
    """Where a job ran: platform, Python, JAX and its devices, cpgjax."""
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "cpgjax": __version__,
    }


def run_job(compute: Callable, figures: str, out: str | Path, **kwargs) -> dict:
    """Run ``compute(**kwargs)``, draw ``plot.<figures>(result, out)``, write ``out/summary.json``
    (with the figure names and the total run time) and return the summary."""
    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = compute(**kwargs)
    from . import plot  # matplotlib only here, never in the numerical core

    paths = getattr(plot, figures)(result, out)
    summary = dict(result.summary)
    summary["figures"] = sorted(str(Path(f).name) for f in paths)
    summary["runtime_s"] = time.perf_counter() - t_start
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
