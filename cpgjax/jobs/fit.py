"""The ``cpgjax fit`` job: fit networks to gait cycles in batches, written as they finish, resumable.

Every target becomes one row of ``DIR/results.csv`` (model, name, status and the reason for any
status but ``CONVERGED``, RMS per joint of the steady-state cycle, of the harmonic-balance start
and of the baseline (the K-harmonic Fourier truncation of the same curve, K matched to the model:
:func:`cpgjax.fit.fourier_rms`), the improvement over the start, periods, Floquet multiplier,
iterations and every fitted parameter) and one entry of the batch's
``DIR/fits/<model>_<first>.npz`` (the fitted parameter arrays, states and cycles). A batch's
``.npz`` is written atomically before its rows, and each row is flushed to disk, so a run killed at
any moment (SIGKILL included) and started again with the same arguments skips the finished targets
and loses none. A target whose design fails (no real harmonic balance) or whose fit fails gets its
row with the status; the others go on.

``DIR/config.json`` records the settings (data, format, model, joints, unit, the optimiser's
:class:`~cpgjax.fit.FitConfig`): a rerun with the same settings resumes, one with other settings
into the same folder is refused, naming what differs. ``DIR/summary.json`` is strict JSON (a value
that is not finite is ``null``, and the entry's ``status`` and ``reason`` say why). A job in
which every target failed raises :class:`FitJobError` (exit code 1) after writing its summary.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh

from .. import fit as F
from .. import modulation as MOD
from ..errors import CpgjaxError, UsageError
from ..gait import (
    GaitCycle,
    load_c3d,
    load_csv,
    load_fukuchi,
    load_fukuchi_dir,
    load_winter,
    normative_gait,
    paper_targets,
)
from ..plot.fit import figures as fit_figures
from ..sharding import agree
from . import atomic_write, check_config, machine_info, mesh_from_args, write_summary

FORMATS = ("winter", "fukuchi", "csv", "c3d")
RESULTS = "results.csv"
#: Statuses of a target with no usable fit (the others, CONVERGED, NOT_CONVERGED and
#: WORSE_THAN_START, carry a stable cycle of the target's period and its errors).
FAILED = ("DESIGN_FAILED", "NON_FINITE", "NO_STABLE_CYCLE")
#: Out-of-sample checks of ``--validate``.
VALIDATIONS = ("subjects", "strides")
#: What ``--across`` fits one modulated network across.
ACROSS = ("speed",)
ACROSS_RESULTS = "across_speed.csv"
#: The joints the paper's CPG reads out: gait data's hip and knee, or its own oscillators.
PAPER_JOINTS = ("hip", "knee", "theta3", "theta9", "theta12")


class FitJobError(CpgjaxError):
    """A ``cpgjax fit`` run in which no target could be fitted."""


def load_targets(data: str | Path, fmt: str, unit: str = "deg", side: str = "R") -> list:
    """The gait cycles of ``data`` (a file or a folder) in format ``fmt``: Winter's three cadences
    from its folder (or one file), every Fukuchi ``WBDS*ang.txt`` of a folder (or one file), every
    ``*.csv`` of a folder (or one file) in the generic format with angles in ``unit``, or every
    ``*.c3d`` of a folder (or one file): the mean of its ``side`` strides (:func:`cpgjax.gait.load_c3d`)."""
    if fmt not in FORMATS:
        raise UsageError(f"fit: --format must be one of {FORMATS}, got {fmt!r}")
    path = Path(data)
    if not path.exists():
        raise UsageError(f"fit: --data {str(path)!r} does not exist")
    if fmt == "winter":
        return [load_winter(path, c) for c in ("slow", "natural", "fast")] if path.is_dir() else [load_winter(path)]
    if fmt == "fukuchi":
        return load_fukuchi_dir(path, side) if path.is_dir() else [load_fukuchi(path, side)]
    files = sorted(path.glob(f"*.{fmt}")) if path.is_dir() else [path]
    if not files:
        raise UsageError(f"fit: no *.{fmt} files in {str(path)!r}")
    if fmt == "c3d":
        return [load_c3d(f, side=side) for f in files]
    return [load_csv(f, unit=unit) for f in files]


def default_tasks() -> list[tuple[str, list, tuple[str, ...] | None]]:
    """The built-in job: Winter's normative curves (embedded, no data needed) with the extended
    network, and the paper's CPG on Winter's natural cadence and on its own targets (Table 2)."""
    winter = [normative_gait(c) for c in ("slow", "natural", "fast")]
    return [
        ("extended", winter, ("hip", "knee", "ankle")),
        ("paper", [winter[1]], ("hip", "knee")),
        ("paper", [paper_targets()], None),
    ]


def _finished(path: Path) -> dict[tuple[str, str], dict]:
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        return {(row["model"], row["name"]): row for row in csv.DictReader(f)}


def _flat_parameters(network) -> dict[str, np.ndarray]:
    """The fitted network's array leaves by path, e.g. ``negative.eps`` -> ``(B, n)``."""
    leaves = jax.tree_util.tree_flatten_with_path(network)[0]
    return {jax.tree_util.keystr(path).lstrip("."): np.asarray(value) for path, value in leaves}


def _parameter_columns(flat: dict[str, np.ndarray], names: Sequence[str], i: int) -> dict[str, float]:
    """One target's parameters as ``{column: value}``: ``negative.eps[theta3]``,
    ``c_product[hip2,hip1]``, ``c_mixed[3]``, ``switch_phase``."""
    out = {}
    for key, value in flat.items():
        v = value[i]
        if v.ndim == 0:
            out[key] = float(v)
        elif v.ndim == 1 and key.endswith("c_mixed"):
            out.update({f"{key}[{e}]": float(x) for e, x in enumerate(v)})
        elif v.ndim == 1:
            out.update({f"{key}[{names[j]}]": float(x) for j, x in enumerate(v)})
        else:
            out.update({f"{key}[{names[a]},{names[b]}]": float(v[a, b]) for a, b in zip(*np.nonzero(v), strict=True)})
    return out


def _rows(result: F.FitResult, flat: dict[str, np.ndarray], names: Sequence[str]) -> list[dict]:
    rows = []
    for i, name in enumerate(result.names):
        row = {
            "model": result.model,
            "name": name,
            "status": F.FitStatus(int(result.status[i])).name,
            "reason": result.reasons[i],
            "converged": bool(result.converged[i]),
            "loss": float(result.loss[i]),
            "iterations": int(result.iterations[i]),
            "target_period_s": float(result.target_period[i]),
            "period_s": float(result.period[i]),
            "cycle_period_s": float(result.cycle_period[i]),
            "multiplier": float(result.multiplier[i]),
        }
        kinds = (
            ("rms", result.rms_deg),
            ("design_rms", result.design_rms_deg),
            ("fourier_rms", result.fourier_rms_deg),
            ("improvement", result.improvement_deg),
        )
        for kind, values in kinds:
            row.update({f"{kind}_{joint}_deg": float(values[i, j]) for j, joint in enumerate(result.joints)})
        row.update({f"fourier_k_{joint}": k for joint, k in zip(result.joints, result.harmonics, strict=True)})
        row.update(_parameter_columns(flat, names, i))
        rows.append(row)
    return rows


def _failed_row(model: str, name: str, status: str, reason: str, joints: Sequence[str]) -> dict:
    row = {"model": model, "name": name, "status": status, "reason": reason, "converged": False}
    row.update({f"{k}_{j}_deg": math.nan for k in ("rms", "design_rms", "fourier_rms", "improvement") for j in joints})
    return row


def _append(path: Path, rows: list[dict]) -> None:
    """Append rows to the results CSV, flushed to disk. Rows of different models carry different
    parameter columns: the header grows, and earlier rows are rewritten under the new header."""
    old = []
    header: list[str] = []
    if path.exists():
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            header = list(reader.fieldnames or [])
            old = list(reader)
    new = [k for row in rows for k in row if k not in header]
    header += list(dict.fromkeys(new))
    mode = "a" if not new and old else "w"
    tmp = path.with_suffix(".tmp") if mode == "w" else path
    with tmp.open(mode, newline="") as f:
        writer = csv.DictWriter(f, fieldnames=header, restval="")
        if mode == "w":
            writer.writeheader()
            writer.writerows(old)
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())
    if mode == "w":
        os.replace(tmp, path)


def _save_npz(path: Path, result: F.FitResult, flat: dict[str, np.ndarray]) -> None:
    arrays = {f"param.{k}": v for k, v in flat.items()}
    keys = ("y0", "period", "target_period", "cycle_period", "multiplier", "loss", "history", "rms_deg")
    for key in (*keys, "fourier_rms_deg", "improvement_deg"):
        arrays[key] = getattr(result, key)
    arrays.update(
        design_rms_deg=result.design_rms_deg,
        fit_rms_deg=result.fit_rms_deg,
        status=result.status,
        cycles=result.cycles,
        design_cycles=result.design_cycles,
        names=np.asarray(result.names),
        joints=np.asarray(result.joints),
        harmonics=np.asarray(result.harmonics),
    )
    atomic_write(path, lambda f: np.savez(f, **arrays))


def _progress(label: str, enabled: bool):
    if not enabled:
        return None, lambda: None
    from tqdm.auto import tqdm

    bar = tqdm(total=1, desc=label, unit="step", file=sys.stderr, leave=True)

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    return update, bar.close


def fit_task(
    out: Path,
    model: str,
    targets: list,
    joints: Sequence[str] | None,
    *,
    config: F.FitConfig,
    batch_size: int,
    progress: bool = True,
    mesh: Mesh | None = None,
) -> None:
    """Fit ``targets`` with the model ``model`` in batches of ``batch_size``, skipping targets
    already in ``out/results.csv``; with ``mesh``, each batch is split over its devices."""
    if model not in F.MODELS:
        raise UsageError(f"fit: --model must be one of {tuple(F.MODELS)}, got {model!r}")
    results_path = out / RESULTS
    (out / "fits").mkdir(parents=True, exist_ok=True)
    done = _finished(results_path)
    left = agree(np.asarray([(model, t.name) not in done for t in targets]))
    todo = [t for t, missing in zip(targets, left, strict=True) if missing]
    for start in range(0, len(todo), batch_size):
        batch = todo[start : start + batch_size]
        models, kept, failed = [], [], []
        for t in batch:
            try:
                models.append(F.MODELS[model](t, joints))
                kept.append(t)
            except ValueError as err:  # no harmonic-balance start: flag the target, fit the others
                print(f"fit: {t.name}: {err}", file=sys.stderr)
                failed.append(_failed_row(model, t.name, "DESIGN_FAILED", str(err), joints or ()))
        if models:
            update, close = _progress(f"{model} {start + 1}-{start + len(batch)} of {len(todo)}", progress)
            result = F.fit(models, kept, config=config, progress=update, mesh=mesh)
            close()
            flat = _flat_parameters(result.network)
            _save_npz(out / "fits" / f"{model}_{kept[0].name}.npz", result, flat)
            _append(results_path, _rows(result, flat, models[0].network.names))
        if failed:
            _append(results_path, failed)


def _half_rms(cycles: np.ndarray, target: np.ndarray) -> dict[str, list[float]]:
    """RMS per joint over the two halves of the cycle (0-50 %, 50-100 % of the target's time)."""
    m = target.shape[0]
    halves = {"half_1": slice(1, m // 2 + 1), "half_2": np.r_[m // 2 + 1 : m, 0]}
    return {k: np.sqrt(np.mean((cycles[h] - target[h]) ** 2, 0)).tolist() for k, h in halves.items()}


def _load_fits(out: Path, model: str) -> dict[str, dict]:
    """Every saved fit of ``model`` in ``out/fits`` by target name: cycles and parameters."""
    fits = {}
    for path in sorted((out / "fits").glob(f"{model}_*.npz")):
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
        for i, name in enumerate(data["names"]):
            fits[str(name)] = {k: v[i] for k, v in data.items() if k not in ("names", "joints", "harmonics")}
            fits[str(name)]["joints"] = tuple(str(j) for j in data["joints"])
            fits[str(name)]["harmonics"] = tuple(int(k) for k in data["harmonics"]) if "harmonics" in data else None
    return fits


def summarise(out: Path, tasks, fits: dict[str, dict], config: F.FitConfig) -> dict:
    """``summary.json``: one entry per target of this job (rows of ``results.csv``), the
    paper-model bounds and the SD of the data, the closed-form check on the paper's targets.
    ``fits``: :func:`_load_fits` of each model."""
    rows = _finished(out / RESULTS)
    entries, checks = [], {}
    for model, targets, _ in tasks:
        for t in targets:
            row = rows[(model, t.name)]
            js = [k[4:-4] for k, v in row.items() if k.startswith("rms_") and k.endswith("_deg") and v != ""]
            entry = {
                "name": t.name,
                "model": model,
                "status": row["status"],
                "converged": row["converged"] == "True",
                "reason": row.get("reason", ""),
                "rms_deg": {j: float(row[f"rms_{j}_deg"]) for j in js},
                "design_rms_deg": {j: float(row[f"design_rms_{j}_deg"]) for j in js},
                "fourier_rms_deg": {j: _float(row.get(f"fourier_rms_{j}_deg")) for j in js},
                "fourier_harmonics": {j: _int(row.get(f"fourier_k_{j}")) for j in js},
                "improvement_deg": {j: _float(row.get(f"improvement_{j}_deg")) for j in js},
            }
            if t.sd:
                entry["sd_deg"] = {j: float(np.mean(t.sd[j])) for j in js if j in t.sd}
            if model == "paper" and t.name in fits[model]:
                if "hip" in js:  # gait data; the paper's own targets lie in the family (bound 0)
                    bound = F.model_class_bound(t, js, config.samples)
                    entry["model_class_bound_deg"] = bound
                    entry["ratio_to_bound"] = {j: entry["rms_deg"][j] / bound[j] for j in js}
                else:
                    target = t.resample(config.samples).array(js)
                    f = fits[model][t.name]
                    checks[t.name] = {
                        "joints": js,
                        "design": _half_rms(f["design_cycles"], target),
                        "fitted": _half_rms(f["cycles"], target),
                    }
            entries.append(entry)
    statuses = [e["status"] for e in entries]
    return {
        "targets": entries,
        "status_counts": {s: statuses.count(s) for s in sorted(set(statuses))},
        "closed_form_check": checks,
        "config": dataclasses.asdict(config),
        "machine": machine_info(),
    }


def _float(cell) -> float:
    return math.nan if cell in (None, "") else float(cell)


def _int(cell) -> int | None:
    return None if cell in (None, "") else int(float(cell))


def modulation(fits: dict[str, dict], config: F.FitConfig) -> dict:
    """Gait modulation from the extended ``fits`` of Winter's cadences: the natural fit
    time-scaled to the slow and fast cadences (exact, same waveform) against those targets, and
    the fits to them."""
    names = {c: f"normative_{c}" for c in ("slow", "natural", "fast")}
    if not all(n in fits for n in names.values()):
        return {}
    natural = fits[names["natural"]]
    joints = list(natural["joints"])
    # a time-scaled network runs the natural cycle at the new period: compare the waveforms
    curves = np.asarray(natural["cycles"])
    summary = {}
    for cadence in ("slow", "fast"):
        target = normative_gait(cadence)
        mse, _ = F.aligned_errors(curves, target.resample(config.samples).array(joints))
        summary[cadence] = {
            "time_scaled_rms_deg": dict(zip(joints, np.sqrt(np.asarray(mse)).tolist(), strict=True)),
            "refit_rms_deg": dict(zip(joints, fits[names[cadence]]["rms_deg"].tolist(), strict=True)),
            "period_s": target.period_s,
        }
    return summary


def _network(template, fit: dict):
    """A fitted network rebuilt from its saved parameters on its model's structure."""
    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = [fit[f"param.{jax.tree_util.keystr(p).lstrip('.')}"] for p, _ in paths]
    return jax.tree_util.tree_unflatten(treedef, leaves)


def transition_run(fits: dict[str, dict], config: F.FitConfig, strides_after: int = 8) -> dict | None:
    """Natural to fast cadence while the extended CPG (``fits``) runs: parameters blended over
    one natural stride; per stride after the ramp, the RMS of the read-out against the fast target."""
    if not {"normative_natural", "normative_fast"} <= set(fits):
        return None
    natural, fast = normative_gait("natural"), normative_gait("fast")
    model = F.extended_model(natural)
    a = _network(model.network, fits["normative_natural"])
    b = _network(F.extended_model(fast).network, fits["normative_fast"])
    t_switch, ramp = 2 * natural.period_s, natural.period_s
    dt = fast.period_s / config.samples
    t1 = t_switch + ramp + strides_after * fast.period_s
    ts, ys = F.transition(a, b, fits["normative_natural"]["y0"], t_switch=t_switch, ramp=ramp, t1=t1, dt=dt)
    angles = np.asarray(ys[:, 0, :]) @ model.readout.T
    target = fast.resample(config.samples).array(model.joints)
    first = int(round((t_switch + ramp) / dt))
    per_stride = []
    for k in range(strides_after):
        window = angles[first + k * config.samples : first + (k + 1) * config.samples]
        mse, _ = F.aligned_errors(window, target)
        per_stride.append(np.sqrt(np.asarray(mse)).tolist())
    return {
        "t_switch_s": t_switch,
        "ramp_s": ramp,
        "per_stride_rms_deg": per_stride,
        "joints": list(model.joints),
        "times_s": np.asarray(ts),
        "angles_deg": angles,
    }


def _subject(target) -> str:
    return target.meta.get("subject") or target.name


def _cycle(name: str, curves: np.ndarray, joints: Sequence[str], period_s, source: str, meta: dict) -> GaitCycle:
    m = curves.shape[0]
    return GaitCycle(
        name=name,
        percent=100.0 * np.arange(m) / m,
        angles={j: curves[:, k] for k, j in enumerate(joints)},
        sd=None,
        period_s=period_s,
        source=source,
        meta=meta,
    )


def validation_pairs(kind: str, targets: list, joints: Sequence[str], samples: int, folds: int = 5) -> list[dict]:
    """The held-out checks of ``--validate kind``, each ``{"name", "left_out", "own", "held_out",
    "training"}``: ``training`` (a cycle to fit) leaves out the data that ``held_out`` (a cycle
    to score on) holds; ``own`` names the target whose in-sample fit is reported beside them.

    ``subjects``: for each target, the mean of the other subjects' targets of the same trial (one
    condition: a Fukuchi trial is one speed) against that target. ``strides``: for targets that
    keep their strides (C3D: ``meta["strides"]``), k-fold over the strides (``folds`` or fewer):
    the mean of the other folds' strides against the mean of the fold's."""
    pairs = []
    if kind == "subjects":
        groups: dict = {}
        for t in targets:
            groups.setdefault(t.meta.get("trial"), []).append(t)
        for trial, group in groups.items():
            subjects = sorted({_subject(t) for t in group})
            if len(subjects) < 3:
                raise UsageError(
                    f"fit: --validate subjects needs at least 3 subjects per trial; trial {trial!r} has {subjects}"
                )
            curves = {t.name: t.resample(samples).array(list(joints)) for t in group}
            for t in group:
                others = [u for u in group if _subject(u) != _subject(t)]
                periods = [u.period_s for u in others]
                training = _cycle(
                    f"population_without_{t.name}",
                    np.mean([curves[u.name] for u in others], axis=0),
                    joints,
                    float(np.mean(periods)) if all(periods) else None,
                    f"mean of {len(others)} subjects (all but {_subject(t)})",
                    {"trial": trial, "left_out": _subject(t)},
                )
                pairs.append(
                    {"name": t.name, "left_out": _subject(t), "own": t.name, "held_out": t, "training": training}
                )
        return pairs
    for t in targets:
        strides = t.meta.get("strides")
        count = 0 if strides is None else len(strides)
        if count < 2:
            raise UsageError(
                f"fit: --validate strides needs several strides per target (C3D input keeps them); {t.name!r} has"
                f" {count}"
            )
        curves = np.asarray(strides)[..., [list(t.joints).index(j) for j in joints]]  # (S, M, J)
        k = min(folds, count)
        periods = np.asarray(t.meta.get("stride_periods_s", [t.period_s or F.DEFAULT_PERIOD] * count), float)
        for fold in range(k):
            test = np.arange(count)[fold::k]
            train = np.setdiff1d(np.arange(count), test)
            label = f"{t.name}_fold{fold + 1}of{k}"
            meta = {"left_out": test.tolist()}
            pairs.append(
                {
                    "name": label,
                    "left_out": test.tolist(),
                    "own": t.name,
                    "held_out": _cycle(
                        f"{label}_test", curves[test].mean(0), joints, float(periods[test].mean()), t.source, meta
                    ),
                    "training": _cycle(
                        f"{label}_train", curves[train].mean(0), joints, float(periods[train].mean()), t.source, meta
                    ),
                }
            )
    return pairs


def _rms_against(curves: np.ndarray, target: np.ndarray) -> np.ndarray:
    mse, _ = F.aligned_errors(np.asarray(curves, np.float32), np.asarray(target, np.float32))
    return np.sqrt(np.asarray(mse, float))


def score_validation(kind: str, model: str, pairs: list[dict], fits: dict, samples: int) -> dict:
    """Out-of-sample errors beside in-sample ones, per held-out check of :func:`validation_pairs`:

    - ``own_fit_in_sample_rms_deg``: the target's own fit on the curve it was fitted to;
    - ``training_fit_in_sample_rms_deg``: the network fitted without the held-out data, on its
      training curve;
    - ``training_fit_out_of_sample_rms_deg``: that network on the held-out curve;
    - ``training_mean_curve_rms_deg``: the baseline, the training curve itself as the prediction.

    Phase-aligned RMS (:func:`cpgjax.fit.aligned_errors`) in degrees; ``median`` per joint over
    the checks; ``skipped`` names the checks whose own or training fit failed (no harmonic
    balance, a non-finite loss, no stable cycle: their rows in ``results.csv`` say why)."""
    rows, skipped = [], []
    usable = (F.FitStatus.CONVERGED, F.FitStatus.NOT_CONVERGED, F.FitStatus.WORSE_THAN_START)
    for pair in pairs:
        own, trained = fits.get(pair["own"]), fits.get(pair["training"].name)
        if trained is None or own is None or any(int(f["status"]) not in usable for f in (own, trained)):
            skipped.append(pair["name"])  # a failed start or fit (its row in results.csv says why)
            continue
        joints = list(trained["joints"])
        held_out = pair["held_out"].resample(samples).array(joints)
        training = pair["training"].resample(samples).array(joints)
        row = {
            "own_fit_in_sample_rms_deg": own["rms_deg"],
            "training_fit_in_sample_rms_deg": trained["rms_deg"],
            "training_fit_out_of_sample_rms_deg": _rms_against(trained["cycles"], held_out),
            "training_mean_curve_rms_deg": _rms_against(training, held_out),
        }
        rows.append(
            {"name": pair["name"], "left_out": pair["left_out"]}
            | {k: dict(zip(joints, np.asarray(v, float).tolist(), strict=True)) for k, v in row.items()}
        )
    keys = [k for k in rows[0] if k.endswith("_deg")] if rows else []
    median = {k: {j: float(np.nanmedian([r[k][j] for r in rows])) for j in rows[0][k]} for k in keys}
    return {"kind": kind, "model": model, "checks": rows, "median": median, "skipped": skipped}


def _default_joints(model: str, targets: list) -> tuple[str, ...]:
    """The joints a model fits when ``--joints`` is not given (as :mod:`cpgjax.fit`'s builders)."""
    common = tuple(j for j in targets[0].joints if all(j in t.joints for t in targets))
    if model == "paper":
        return ("hip", "knee") if "hip" in common else ("theta3", "theta9", "theta12")
    return common


def check_joints(targets: list, joints: Sequence[str] | None, model: str) -> None:
    """Refuse, as a usage error listing the data's joints, joints that some target lacks, and for
    the paper model joints that its CPG cannot read out."""
    common = [j for j in targets[0].joints if all(j in t.joints for t in targets)]
    if joints is not None:
        missing = [j for j in joints if j not in common]
        if missing or not joints:
            raise UsageError(
                f"fit: --joints: no joint(s) {', '.join(map(repr, missing)) or '(none given)'} in the data;"
                f" it has {', '.join(common) or '(no joint common to every target)'}"
            )
    if model == "paper":
        used = joints if joints is not None else _default_joints(model, targets)
        bad = [j for j in used if j not in PAPER_JOINTS or j not in common]
        if bad:
            raise UsageError(
                f"fit: the paper model reads out hip and knee (or the paper's theta3, theta9, theta12); cannot fit"
                f" {', '.join(map(repr, bad))}; the data has {', '.join(common)}; use --model extended for other joints"
            )


def settings(data, fmt, model, joints, unit, config: F.FitConfig, validate=None, side="R", across=None) -> dict:
    """What ``config.json`` records: everything that changes a target's row."""
    extra = {} if across is None else {"across": across, "degree": MOD_DEGREE}
    return extra | {
        "validate": validate,
        "side": side,
        "data": None if data is None else str(Path(data).resolve()),
        "format": fmt,
        "model": model if data is not None else "built-in tasks",
        "joints": None if joints is None else list(joints),
        "unit": unit,
        "fit": dataclasses.asdict(config),
    }


def run(
    out: str | Path,
    *,
    data: str | Path | None = None,
    fmt: str | None = None,
    joints: Sequence[str] | None = None,
    model: str = "extended",
    unit: str = "deg",
    side: str = "R",
    batch_size: int = 256,
    steps: int | None = None,
    validate: str | None = None,
    across: str | None = None,
    progress: bool = True,
    mesh: Mesh | None = None,
) -> dict:
    """The ``cpgjax fit`` job. Without ``data``: :func:`default_tasks` and the gait modulation.
    ``validate``: ``"subjects"`` also fits, for each target, a population network to the mean of
    the other subjects and scores it on the one left out; ``"strides"`` fits the mean of some of
    a target's strides and scores it on the others (k-fold; :func:`validation_pairs`,
    :func:`score_validation`, ``summary["validation"]``). ``across``: ``"speed"`` fits, per
    subject, one speed-modulated network (:mod:`cpgjax.modulation`) and scores it
    leave-one-speed-out beside the per-speed fits and Fourier-coefficient interpolation
    (:func:`across_speed`, ``summary["across_speed"]``).
    With ``mesh`` (:func:`cpgjax.sharding.batch_mesh`), the batch fits are split over its devices.
    Raises :class:`~cpgjax.errors.UsageError` for bad settings (before anything is fitted) and
    :class:`FitJobError` when every target failed."""
    t_start = time.perf_counter()
    if model not in F.MODELS:
        raise UsageError(f"fit: --model must be one of {tuple(F.MODELS)}, got {model!r}")
    out = Path(out)
    joints = tuple(joints) if joints else None
    if data is None:
        tasks = default_tasks()
    else:
        if fmt is None:
            raise UsageError("fit: --data needs --format (winter, fukuchi, csv or c3d)")
        targets = load_targets(data, fmt, unit, side)
        check_joints(targets, joints, model)
        tasks = [(model, targets, joints)]
    config = F.FitConfig() if steps is None else F.FitConfig(steps=steps, chunks=10 if steps % 10 == 0 else 1)
    pairs = None
    subjects = None
    if across is not None:
        if across not in ACROSS:
            raise UsageError(f"fit: --across must be one of {ACROSS}, got {across!r}")
        if data is None or validate is not None:
            raise UsageError(
                "fit: --across speed needs --data (each subject's trials at several speeds), no --validate"
            )
        subjects = speed_groups(targets)
    if validate is not None:
        if validate not in VALIDATIONS:
            raise UsageError(f"fit: --validate must be one of {VALIDATIONS}, got {validate!r}")
        if data is None:
            raise UsageError("fit: --validate needs --data (a batch of subjects)")
        used = joints or _default_joints(model, targets)
        pairs = validation_pairs(validate, targets, used, config.samples)
        tasks.append((model, [p["training"] for p in pairs], tuple(used)))
    out.mkdir(parents=True, exist_ok=True)
    check_config(out, settings(data, fmt, model, joints, unit, config, validate, side, across), "fit")
    for name, targets, task_joints in tasks:
        fit_task(out, name, targets, task_joints, config=config, batch_size=batch_size, progress=progress, mesh=mesh)
    fits = {name: _load_fits(out, name) for name in dict.fromkeys(task[0] for task in tasks)}
    summary = summarise(out, tasks, fits, config)
    if pairs is not None:
        summary["validation"] = score_validation(validate, model, pairs, fits[model], config.samples)
    if subjects is not None:
        used = joints or _default_joints(model, targets)
        summary["across_speed"] = across_speed(out, model, subjects, used, config, batch_size, progress)
    transient = None
    if data is None:
        summary["modulation"] = modulation(fits["extended"], config)
        transient = transition_run(fits["extended"], config)
        if transient:
            summary["transition"] = {k: transient[k] for k in ("t_switch_s", "ramp_s", "per_stride_rms_deg", "joints")}

    figures = fit_figures(out, tasks, fits, transient)
    summary["figures"] = sorted(Path(f).name for f in figures)
    summary["wall_time_s"] = time.perf_counter() - t_start
    summary = write_summary(out, summary)
    failed = [e for e in summary["targets"] if e["status"] in FAILED]
    if failed and len(failed) == len(summary["targets"]):
        raise FitJobError(
            f"fit: every one of the {len(failed)} target(s) failed ({summary['status_counts']});"
            f" the first: {failed[0]['name']}: {failed[0]['status']}: {failed[0]['reason']}; see {out / RESULTS}"
        )
    return summary


def main(args) -> dict:
    """``cpgjax fit``: the summary's headline keys."""
    if args.batch_size < 1 or (args.steps is not None and args.steps < 1):
        raise UsageError(f"--batch-size and --steps must be >= 1, got {args.batch_size} and {args.steps}")
    summary = run(
        args.out,
        data=args.data,
        fmt=args.format,
        joints=args.joints.split(",") if args.joints else None,
        model=args.model,
        unit=args.unit,
        side=args.side,
        batch_size=args.batch_size,
        steps=args.steps,
        validate=args.validate,
        across=args.across,
        mesh=mesh_from_args(args),
    )
    brief = {k: summary[k] for k in ("targets", "status_counts", "wall_time_s")}
    if "validation" in summary:
        brief["validation_median"] = summary["validation"]["median"]
    if "across_speed" in summary:
        brief["across_speed_median"] = summary["across_speed"]["median"]
    return brief


#: The polynomial degree in speed of ``--across speed`` (a line: three training speeds per fold).
MOD_DEGREE = 1


def speed_groups(targets: list) -> dict[str, list]:
    """The targets by subject (``meta["subject"]``) for ``--across speed``, each sorted by speed;
    a usage error names a target without a speed, a subject with fewer than 3 or repeated speeds."""
    groups: dict[str, list] = {}
    for t in targets:
        groups.setdefault(_subject(t), []).append(t)
    for subject, group in groups.items():
        try:
            MOD._check_speeds(subject, group, MOD_DEGREE)
        except ValueError as err:
            raise UsageError(f"fit: --across speed: {err}") from None
        group.sort(key=lambda t: float(t.meta["speed_mps"]))
    return groups


def _save_modulated(path: Path, result: MOD.SpeedFit) -> None:
    model = result.model
    arrays = {"speeds": result.speeds, "rms_deg": result.rms_deg, "names": np.asarray(result.names)}
    if model is not None:
        arrays |= {f"coef.{k}": np.asarray(v) for k, v in model.coefficients.items()}
        arrays |= {"y0": np.asarray(model.y0), "center": np.asarray(model.center), "half_range": model.half_range}
    atomic_write(path, lambda f: np.savez(f, **arrays))


def across_speed(
    out: Path, model: str, subjects: dict[str, list], joints, config: F.FitConfig, batch_size: int, progress: bool
) -> dict:
    """``--across speed``: per subject, the speed-modulated network fitted on all its speeds and on
    all but each one (:func:`cpgjax.modulation.leave_one_speed_out`), one row per (subject,
    left-out speed, joint) in ``DIR/across_speed.csv`` beside the subject's per-speed fit at that
    speed (in-sample, from ``results.csv``) and the Fourier-coefficient interpolation
    (out-of-sample, the baseline). Subjects already in the table are skipped (resume); each batch
    of subjects is written when it finishes. Returns the summary's ``across_speed`` entry: the
    medians over subjects, left-out speeds and joints (rows where both the model and the baseline
    have a value; the in-sample columns over those of them that have one), by joint and by
    interpolation/extrapolation, and whether the target (the model's median at most the
    baseline's) is met, also with every left-out speed where the model has no cycle counted as
    worse than any baseline (``*_failures_as_worst``, medians over all rows)."""
    path = out / ACROSS_RESULTS
    (out / "fits").mkdir(parents=True, exist_ok=True)
    done = {}
    if path.exists():
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                done.setdefault(row["subject"], []).append(row)
    own = _finished(out / RESULTS)
    todo = [s for s in subjects if s not in done]
    per_batch = max(1, batch_size // 5)  # a subject of S speeds is S + 1 lanes
    for start in range(0, len(todo), per_batch):
        batch = {s: subjects[s] for s in todo[start : start + per_batch]}
        update, close = _progress(f"speed-modulated {model}: {', '.join(batch)}", progress)
        full, rows = MOD.leave_one_speed_out(batch, joints=joints, model=model, degree=MOD_DEGREE, config=config,
                                             progress=update)  # fmt: skip
        close()
        for subject, result in full.items():
            _save_modulated(out / "fits" / f"modulated_{model}_{subject}.npz", result)
        for row in rows:
            fitted = own.get((model, row["left_out"]), {})
            ok = fitted.get("status") not in (None, *FAILED)
            row["per_speed_fit_rms_deg"] = _float(fitted.get(f"rms_{row['joint']}_deg")) if ok else math.nan
        _append(path, rows)
    with path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["subject"] in subjects]
    keys = ("modulated_rms_deg", "fourier_interpolation_rms_deg", "per_speed_fit_rms_deg",
            "modulated_all_speeds_rms_deg", "fourier_truncation_rms_deg")  # fmt: skip

    def medians(selected):
        both = [r for r in selected if all(np.isfinite(_float(r[k])) for k in keys[:2])]
        out = {k: float(np.nanmedian([_float(r[k]) for r in both])) if both else math.nan for k in keys}
        # a left-out speed where the model has no cycle counted as a loss against the baseline
        worst = [_float(r[keys[0]]) if np.isfinite(_float(r[keys[0]])) else math.inf for r in selected]
        return out | {
            "rows": len(both),
            "rows_without_model_cycle": len(selected) - len(both),
            "modulated_rms_deg_failures_as_worst": float(np.median(worst)) if selected else math.nan,
        }

    median = medians(rows)
    return {
        "model": model,
        "degree": MOD_DEGREE,
        "joints": list(joints),
        "table": ACROSS_RESULTS,
        "median": median,
        "median_by_joint": {j: medians([r for r in rows if r["joint"] == j]) for j in joints},
        "median_by_kind": {k: medians([r for r in rows if r["kind"] == k]) for k in ("interpolation", "extrapolation")},
        "target_met": bool(median["modulated_rms_deg"] <= median["fourier_interpolation_rms_deg"]),
        "target_met_failures_as_worst": bool(
            median["modulated_rms_deg_failures_as_worst"] <= float(np.median([_float(r[keys[1]]) for r in rows]))
        ),
        "failed": [
            {"subject": r["subject"], "left_out": r["left_out"], "joint": r["joint"], "reason": r["reason"]}
            for r in rows
            if not np.isfinite(_float(r["modulated_rms_deg"]))
        ],
        "in_sample": ["modulated_all_speeds_rms_deg", "per_speed_fit_rms_deg", "fourier_truncation_rms_deg"],
        "out_of_sample": ["modulated_rms_deg", "fourier_interpolation_rms_deg"],
    }
