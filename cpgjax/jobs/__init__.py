"""The ``cpgjax`` commands, one module per command (``reproduce``, ``recovery``, ``fit``, ``phase``,
``walk``, ``robustness``, ``search``), and what they share: the machine record of ``summary.json`` and the run
wrapper. Each job draws its figures with the module of the same name in ``cpgjax.plot``."""

from __future__ import annotations

import json
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from .. import __version__
from ..errors import UsageError


def machine_info() -> dict:
    """Where a job ran: platform, Python, JAX and its devices, cpgjax."""
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "cpgjax": __version__,
    }


def run_job(compute: Callable, figures: Callable, out: str | Path, **kwargs) -> dict:
    """Run ``compute(**kwargs)``, draw ``figures(result, out)``, write ``out/summary.json``
    (with the figure names and the total run time) and return the summary."""
    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = compute(**kwargs)
    paths = figures(result, out)
    summary = dict(result.summary)
    summary["figures"] = sorted(str(Path(f).name) for f in paths)
    summary["runtime_s"] = time.perf_counter() - t_start
    return write_summary(out, summary)


def strict(value, path: str = "", found: dict | None = None):
    """``value`` as strict JSON data: numpy scalars and arrays as numbers and lists, tuples as
    lists, and every non-finite float (NaN, +-inf) as ``None``, its place and value recorded in
    ``found`` (``{"targets[2].rms_deg.hip": "nan"}``) when given."""
    if isinstance(value, dict):
        return {str(k): strict(v, f"{path}.{k}" if path else str(k), found) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v, f"{path}[{i}]", found) for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return strict(value.tolist(), path, found)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if math.isfinite(value):
            return float(value)
        if found is not None:
            found[path] = str(float(value))
        return None
    return value


def atomic_write(path: str | Path, write: Callable) -> None:
    """``write(f)`` into a binary file beside ``path``, synced, then moved onto ``path``: a reader
    (or a process writing the same folder side by side, whose temporary file is its own) finds
    the whole old file or the whole new one, never a part."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, value) -> None:
    text = (json.dumps(value, indent=2, allow_nan=False) + "\n").encode()
    atomic_write(path, lambda f: f.write(text))


def write_summary(out: str | Path, summary: dict) -> dict:
    """Write ``out/summary.json`` as strict JSON (RFC 8259: no NaN or Infinity) and return what was
    written. A non-finite value becomes ``null``, and ``non_finite`` says which and what they were
    (``{"targets[0].rms_deg.hip": "nan"}``), so that a ``null`` always has its reason beside it:
    the entry's own status where it has one (a failed fit), this record otherwise."""
    found: dict[str, str] = {}
    clean = strict(summary, "", found)
    if found:
        clean["non_finite"] = found
    _write_json(Path(out) / "summary.json", clean)
    return clean


def check_config(out: str | Path, config: dict, job: str) -> None:
    """Record a resumable job's settings in ``out/config.json``, or, where the folder holds a run,
    refuse other settings (a :class:`UsageError` naming each key that differs, with both values):
    the same settings resume, other ones would mix two runs' results in one folder."""
    path = Path(out) / "config.json"
    now = json.loads(json.dumps(strict(config)))  # tuples and numpy values as JSON reads them
    if path.exists():
        saved = json.loads(path.read_text())
        differs = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        if differs:
            detail = ", ".join(f"{k}: {saved.get(k)!r} there, {now.get(k)!r} now" for k in differs)
            raise UsageError(f"{job}: {out} holds a run with other settings ({detail}); use another --out")
    else:
        _write_json(path, now)


def mesh_from_args(args):
    """Join the multi-host run if ``--distributed`` asks; the mesh of the chosen ``--devices`` (None
    for one device). Processes other than 0 write their copy of the outputs to a temporary folder."""
    launch = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed:
        if args.devices is not None:
            raise UsageError("--devices splits a one-host run; a --distributed run uses every device of every host")
        from ..sharding import initialize

        initialize(*launch)
    elif any(x is not None for x in launch):
        raise UsageError("--coordinator, --num-processes and --process-id need --distributed")
    from ..sharding import batch_mesh

    count = len(jax.devices()) if args.devices is None else args.devices
    if not 1 <= count <= len(jax.devices()):
        raise UsageError(f"--devices must be in 1..{len(jax.devices())} (this machine's devices), got {count}")
    if jax.process_index() > 0:
        args.out = tempfile.mkdtemp(prefix=f"cpgjax-process{jax.process_index()}-")
    return None if count == 1 else batch_mesh(count)
