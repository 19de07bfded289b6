"""Matplotlib figures. Imported lazily by the job layer; the numerical core never imports it."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .presets import PAPER_NAMES  # noqa: E402

_LABELS = {"theta3": r"$\theta_3$ (knee)", "theta9": r"$\theta_9$ (hip)", "theta12": r"$\theta_{12}$ (knee)"}


def hybrid_oscillator(ts, ys, path: Path) -> Path:
    """Fig. 3-4: x and x' of the hybrid oscillator over time, and its phase portrait."""
    fig, (ax_t, ax_p) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax_t.plot(ts, ys[0, :, 0], label=r"$x$")
    ax_t.plot(ts, ys[0, :, 1], label=r"$\dot x$")
    ax_t.set(xlabel="t (s)", title=r"Hybrid oscillator, $\varepsilon=p=\delta=q=\Omega=1$, $x_0=0$")
    ax_t.legend()
    for k in range(ys.shape[0]):
        ax_p.plot(ys[k, :, 0], ys[k, :, 1], lw=1)
        ax_p.plot(ys[k, 0, 0], ys[k, 0, 1], "o", ms=4, color=ax_p.lines[-1].get_color())
    ax_p.set(xlabel=r"$x$", ylabel=r"$\dot x$", title="Phase portrait (Fig. 4)")
    ax_p.set_aspect("equal", adjustable="datalim")
    return _save(fig, path)


def joint_angles(ts, ys, target, path: Path) -> Path:
    """Fig. 6: the CPG's angles over two steady-state cycles with the designed targets."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, PAPER_NAMES, strict=True)):
        ax.plot(ts, ys[:, 0, j], label="CPG (simulated)")
        ax.plot(ts, target[:, j], "--", label="target, eqs. (20)-(22)")
        ax.set(ylabel=f"{_LABELS[name]} (deg)")
    axes[0].legend(loc="upper right")
    axes[-1].set(xlabel="t from a hip maximum (s)")
    fig.suptitle("Steady state of the 3-oscillator CPG (Fig. 6)")
    return _save(fig, path)


def limit_cycles(ys, target, target_dot, path: Path) -> Path:
    """Fig. 7: the limit cycles (angle vs velocity) with the targets."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for j, (ax, name) in enumerate(zip(axes, PAPER_NAMES, strict=True)):
        ax.plot(ys[:, 0, j], ys[:, 1, j], label="CPG")
        ax.plot(target[:, j], target_dot[:, j], "--", label="target")
        ax.set(xlabel=f"{_LABELS[name]} (deg)", ylabel="velocity (deg/s)")
    axes[0].legend()
    fig.suptitle("Limit cycles (Fig. 7)")
    return _save(fig, path)


def recovery(ts, ys, cycle, error, path: Path) -> Path:
    """The recovery example: angles from the disturbed start, and the distance to the cycle."""
    fig = plt.figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(2, 3)
    ax_t = fig.add_subplot(grid[0, :])
    for j, name in enumerate(PAPER_NAMES):
        ax_t.plot(ts, ys[:, 0, j], label=_LABELS[name])
    ax_t.set(xlabel="t (s)", ylabel="angle (deg)", title=r"Recovery from $\theta=(-3, 40, 3)$ deg, zero velocities")
    ax_t.legend(loc="upper right")
    ax_e = ax_t.twinx()
    ax_e.semilogy(ts, np.maximum(error, 1e-3), color="k", lw=0.8, alpha=0.6)
    ax_e.axhline(1.0, color="k", ls=":", lw=0.8)
    ax_e.set(ylabel="distance to cycle (deg)")
    for j, name in enumerate(PAPER_NAMES):
        ax = fig.add_subplot(grid[1, j])
        ax.plot(ys[:, 0, j], ys[:, 1, j], lw=0.7, label="from the disturbed start")
        ax.plot(cycle[:, 0, j], cycle[:, 1, j], "k--", lw=1.2, label="limit cycle")
        ax.set(xlabel=f"{_LABELS[name]} (deg)", ylabel="deg/s")
    fig.axes[-1].legend(fontsize=8)
    return _save(fig, path)


def stick_diagram(points: dict, step_length_m: float, path: Path, every: int = 20, title: str | None = None) -> Path:
    """Fig. 10: stick diagram of the planar biped walking with the CPG's angles (the trunk too
    where ``points`` has one)."""
    fig, ax = plt.subplots(figsize=(12, 3.8))
    n = points["hip"].shape[0]
    for k in range(0, n, every):
        if "trunk" in points:
            trunk = np.stack([points["hip"][k], points["trunk"][k]])
            ax.plot(trunk[:, 0], trunk[:, 1], color="k", lw=0.8, alpha=0.8)
        for leg, color in (("a", "tab:blue"), ("b", "tab:red")):
            chain = np.stack(
                [points["hip"][k], points[f"knee_{leg}"][k], points[f"ankle_{leg}"][k], points[f"toe_{leg}"][k]]
            )
            ax.plot(chain[:, 0], chain[:, 1], color=color, lw=0.8, alpha=0.8)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set(
        xlabel="x (m)",
        ylabel="z (m)",
        title=title or f"Stick diagram (Fig. 10): step length {step_length_m:.3f} m (paper: 0.63 m)",
    )
    ax.set_aspect("equal")
    return _save(fig, path)


def reproduction_figures(result, out: Path) -> list[Path]:
    """All figures of ``cpgjax reproduce``."""
    half = result.cycle_ts <= result.cycle_ts[-1] / 2
    s = result.summary
    return [
        hybrid_oscillator(result.hybrid_ts, result.hybrid_ys, out / "fig3_4_hybrid_oscillator.png"),
        joint_angles(result.cycle_ts, result.cycle_ys, result.target_theta, out / "fig6_joint_angles.png"),
        limit_cycles(result.cycle_ys[half], result.target_theta, result.target_dtheta, out / "fig7_limit_cycles.png"),
        recovery(
            result.recovery_ts,
            result.recovery_ys,
            result.cycle_ys[half],
            result.recovery_error_deg,
            out / "recovery.png",
        ),
        stick_diagram(result.walk_points, s["step_length_m"], out / "fig10_stick_diagram.png"),
    ]


_KIND_LABELS = {"hybrid": "hybrid", "vdp": "van der Pol", "rayleigh": "Rayleigh"}
_BASIS_SHORT = {"same_eps": "same eps", "equal_total_damping": "equal total"}
_BASIS_LABELS = {
    "same_eps": "same eps (vdP eps, Rayleigh delta = hybrid's)",
    "equal_total_damping": "equal total damping",
}


def recovery_vs_damping(study, path: Path) -> Path:
    """Median (IQR band) recovery time and leading Floquet multiplier against the damping, per
    oscillator type and comparison basis."""
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), sharex=True)
    for col, basis in enumerate(("same_eps", "equal_total_damping")):
        for kind, style in (("hybrid", "-o"), ("vdp", "--s"), ("rayleigh", ":^")):
            curve = study.sweep[basis, kind]
            line = axes[0, col].plot(study.damping, curve["median"], style, label=_KIND_LABELS[kind])[0]
            axes[0, col].fill_between(study.damping, curve["q25"], curve["q75"], color=line.get_color(), alpha=0.15)
            # float32 monodromy matrices resolve multipliers down to about 1e-6
            axes[1, col].semilogy(study.damping, np.maximum(curve["multiplier"], 1e-7), style, label=_KIND_LABELS[kind])
        axes[0, col].set(xscale="log", yscale="log", ylabel="recovery time (periods)", title=_BASIS_LABELS[basis])
        axes[1, col].set(xlabel=r"hybrid $\varepsilon = \delta$", ylabel="leading Floquet multiplier")
        axes[0, col].legend()
    fig.suptitle("Recovery of single oscillators designed to the same amplitude and frequency")
    return _save(fig, path)


def recovery_phase_plane(study, path: Path) -> Path:
    """One perturbation (the same in each cycle's scale) of each oscillator type at the default
    damping: the path in the phase plane, and its distance to the orbit over time."""
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.2))
    for ax, kind in zip(axes[:3], ("hybrid", "vdp", "rayleigh"), strict=True):
        orbit, ys = study.orbits[kind], study.paths[kind]
        ax.plot(ys[:, 0, 0], ys[:, 1, 0], lw=0.8, label="perturbed")
        ax.plot(orbit[:, 0, 0], orbit[:, 1, 0], "k--", lw=1.2, label="limit cycle")
        ax.plot(ys[0, 0, 0], ys[0, 1, 0], "o", ms=4)
        ax.set(xlabel="x (deg)", ylabel="x' (deg/s)", title=_KIND_LABELS[kind])
        axes[3].semilogy(study.path_periods, study.path_distance[kind], label=_KIND_LABELS[kind])
    axes[0].legend(fontsize=8)
    axes[3].axhline(study.summary["setup"]["tol_fraction_of_scale"], color="k", ls=":", lw=0.8)
    axes[3].set(xlabel="t (periods)", ylabel="distance to the orbit (fraction of scale)", title="same eps basis")
    axes[3].legend(fontsize=8)
    return _save(fig, path)


def isochron_maps(study, path: Path) -> Path:
    """Isochrons (level sets of the asymptotic phase) of the three oscillator types."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    x, v = study.isochron_grid
    levels = np.linspace(0, 2 * np.pi, 13)
    for ax, kind in zip(axes, ("hybrid", "vdp", "rayleigh"), strict=True):
        phase = study.isochrons[kind]
        ax.contourf(x, v, phase, levels=levels, cmap="twilight")
        ax.contour(x, v, np.cos(phase), levels=[-0.5, 0.5], colors="w", linewidths=0.4)
        orbit = study.isochron_orbits[kind]
        ax.plot(orbit[:, 0, 0], orbit[:, 1, 0], "k", lw=1.5)
        ax.set(xlabel="x (deg)", ylabel="x' (deg/s)", title=f"{_KIND_LABELS[kind]}")
    fig.suptitle(
        f"Asymptotic phase (12 isochron bands), equal total damping, hybrid eps = delta = {study.isochron_damping}"
    )
    return _save(fig, path)


def cpg_recovery(study, path: Path) -> Path:
    """The paper's CPG: distance to its orbit after joint-angle perturbations, and recovery times
    of the CPG and of its van der Pol and Rayleigh counterparts."""
    fig, (ax_d, ax_h) = plt.subplots(1, 2, figsize=(13, 4.5))
    dist = study.cpg_distance
    checks = study.summary["setup"]["checks_per_period"]
    t = np.arange(dist.shape[0]) / checks
    ax_d.semilogy(t, np.maximum(dist, 1e-6), lw=0.7, color="tab:blue", alpha=0.7)
    ax_d.axhline(study.summary["setup"]["tol_fraction_of_scale"], color="k", ls=":", lw=0.8)
    ax_d.set(
        xlabel="t (hip periods)",
        ylabel="distance to the orbit (fraction of scale)",
        title="paper's CPG, 16 perturbations",
    )
    labels, data = [], []
    for (basis, kind), times in study.cpg_times.items():
        if kind == "hybrid" and basis != "same_eps":
            continue
        labels.append("hybrid (paper)" if kind == "hybrid" else f"{_KIND_LABELS[kind]}\n{_BASIS_SHORT[basis]}")
        data.append(np.where(np.isnan(times), np.inf, times))
    ax_h.boxplot([d[np.isfinite(d)] for d in data], tick_labels=labels, showfliers=False)
    ax_h.set(ylabel="recovery time (hip periods)", title="3-oscillator CPGs designed to the same targets")
    return _save(fig, path)


def recovery_figures(study, out: Path) -> list[Path]:
    """All figures of ``cpgjax recovery``."""
    return [
        recovery_vs_damping(study, out / "recovery_vs_damping.png"),
        recovery_phase_plane(study, out / "recovery_phase_plane.png"),
        isochron_maps(study, out / "isochrons.png"),
        cpg_recovery(study, out / "cpg_recovery.png"),
    ]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fit_figures(out: Path, tasks, fits_by_model: dict[str, dict], transient: dict | None) -> list[Path]:
    """The ``cpgjax fit`` figures: per model, the fitted steady-state cycles (solid) and the
    harmonic-balance starts (dotted) against the data with its SD band (up to six targets), the
    RMS per joint over all targets; and the gait transition of the built-in job."""
    paths = []
    for k, (model, targets, _) in enumerate(tasks):
        fits = fits_by_model[model]
        shown = [t for t in targets if t.name in fits][:6]
        if not shown:
            continue
        joints = fits[shown[0].name]["joints"]
        fig, axes = plt.subplots(len(shown), len(joints), figsize=(3.6 * len(joints), 2.4 * len(shown)), squeeze=False)
        for row, target in zip(axes, shown, strict=True):
            f = fits[target.name]
            m = f["cycles"].shape[0]
            grid = target.resample(m)
            pct = grid.percent
            for j, (ax, joint) in enumerate(zip(row, joints, strict=True)):
                data = grid.angles[joint]
                if grid.sd:
                    ax.fill_between(pct, data - grid.sd[joint], data + grid.sd[joint], color="0.85", label="data SD")
                ax.plot(pct, data, "k", lw=1.5, label="data")
                ax.plot(pct, f["design_cycles"][:, j], ":", label=f"start {f['design_rms_deg'][j]:.2f} deg")
                ax.plot(pct, f["cycles"][:, j], label=f"fitted {f['rms_deg'][j]:.2f} deg")
                ax.set(title=f"{target.name}: {joint}", xlabel="% of cycle", ylabel="deg")
                ax.legend(fontsize=7)
        paths.append(_save(fig, out / f"fit_{k}_{model}_cycles.png"))
        fitted = [t for t in targets if t.name in fits]
        if len(fitted) > 1:
            fig, ax = plt.subplots(figsize=(6, 3.6))
            rms = np.stack([fits[t.name]["rms_deg"] for t in fitted])
            ax.boxplot([r[np.isfinite(r)] for r in rms.T])
            ax.set_xticks(np.arange(1, len(joints) + 1), list(joints))
            ax.set(ylabel="steady-state RMS (deg)", title=f"{model}: {len(rms)} targets")
            paths.append(_save(fig, out / f"fit_{k}_{model}_rms.png"))
    if transient:
        fig, ax = plt.subplots(figsize=(9, 3.8))
        for j, joint in enumerate(transient["joints"]):
            ax.plot(transient["times_s"], transient["angles_deg"][:, j], label=joint)
        t0, ramp = transient["t_switch_s"], transient["ramp_s"]
        ax.axvspan(t0, t0 + ramp, color="0.9", label="parameters blended")
        ax.set(xlabel="t (s)", ylabel="deg", title="Natural to fast cadence while the CPG runs")
        ax.legend(fontsize=8, ncol=4)
        paths.append(_save(fig, out / "fit_transition.png"))
    return paths


def _pct_phase(phase):
    return 100 * np.asarray(phase) / (2 * np.pi)


def phase_figures(run, out: Path) -> list[Path]:
    """The ``cpgjax phase`` figures: the sensor models against their templates; Heliot & Espiau's
    Fig. 5 (one sensor: input, observer state against the model's cycle, phase), Fig. 6 (the
    sensors' phases and the fused one), the errors over the test part, and Fig. 7 (a knee
    reference trajectory indexed by the estimated phase)."""
    paths = []
    fit, sensors, test = run.training.fit, run.sensors, run.test
    fig, axes = plt.subplots(1, len(sensors), figsize=(3.8 * len(sensors), 3.2), squeeze=False)
    for k, (ax, s) in enumerate(zip(axes[0], sensors, strict=True)):
        pct = 100 * np.arange(fit.templates.shape[1]) / fit.templates.shape[1]
        ax.plot(pct, fit.templates[k], "k", lw=1.5, label="training mean stride")
        ax.plot(np.linspace(0, 100, fit.cycles.shape[1], endpoint=False), fit.cycles[k], label="eq. (2) limit cycle")
        ax.set(title=f"{s}: RMS {float(fit.model.rms[k]):.3g} {test.units.get(s, '')}", xlabel="% of stride")
        ax.legend(fontsize=7)
    paths.append(_save(fig, out / "phase_sensor_models.png"))

    main = run.estimates[run.fusion]
    period = run.training.period_s
    t0 = test.t[0] + 2 * period
    shown = (test.t >= t0) & (test.t < t0 + 3 * period)
    t = test.t[shown]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8))
    axes[0].plot(t, test.signals[sensors[0]][shown])
    axes[0].set(xlabel="t (s)", ylabel=f"{sensors[0]} {test.units.get(sensors[0], '')}", title="Sensor input")
    state = np.asarray(main.state[:, 0])[shown]
    axes[1].plot(state[:, 0], state[:, 1], ":", label="observer estimate")
    orbit = fit.orbit[0]
    axes[1].plot(
        np.append(orbit[:, 0], orbit[0, 0]), np.append(orbit[:, 1], orbit[0, 1]), "k", label="model limit cycle"
    )
    axes[1].set(xlabel=r"$\hat x_1$", ylabel=r"$\hat x_2$", title="Observer state in the phase plane")
    axes[1].legend(fontsize=8)
    axes[2].plot(t, _pct_phase(np.asarray(main.phases[:, 0])[shown]), label="estimated")
    if run.reference is not None:
        axes[2].plot(t, _pct_phase(run.reference[shown]), "k--", lw=1, label="reference (heel strikes)")
    axes[2].set(xlabel="t (s)", ylabel="phase (%)", title=f"Phase from {sensors[0]} (isochrons)")
    axes[2].legend(fontsize=8)
    paths.append(_save(fig, out / "phase_single_sensor.png"))

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for k, s in enumerate(sensors):
        axes[0].plot(t, _pct_phase(np.asarray(main.phases[:, k])[shown]), lw=1, label=s)
    axes[0].set(ylabel="phase (%)", title="Estimated phases of the sensors")
    axes[0].legend(fontsize=8)
    for name, e in run.estimates.items():
        axes[1].plot(t, _pct_phase(np.asarray(e.phase)[shown]), label=f"fused ({name})")
    if run.reference is not None:
        axes[1].plot(t, _pct_phase(run.reference[shown]), "k--", lw=1, label="reference")
    axes[1].set(xlabel="t (s)", ylabel="phase (%)", title="Fused phase")
    axes[1].legend(fontsize=8)
    paths.append(_save(fig, out / "phase_fusion.png"))

    if run.reference is not None:
        fig, ax = plt.subplots(figsize=(10, 4))

        def err(phase):
            return 100 * np.mod(np.asarray(phase) - run.reference + np.pi, 2 * np.pi) / (2 * np.pi) - 50

        for name, e in run.estimates.items():
            ax.plot(test.t, err(e.phase), lw=1, label=f"fused ({name})")
        ax.plot(test.t, err(main.phases[:, 0]), lw=0.6, alpha=0.7, label=f"{sensors[0]} alone")
        ax.plot(
            test.t, err(run.baselines["adaptive_hopf"][:, 0]), lw=0.6, alpha=0.7, label=f"adaptive Hopf on {sensors[0]}"
        )
        if run.speed_change_s is not None:
            ax.axvline(run.speed_change_s, color="k", lw=0.8, ls="--", label="speed change")
        ax.set(
            xlabel="t (s)", ylabel="phase error (% of stride)", ylim=(-20, 20), title="Phase error over the test part"
        )
        ax.legend(fontsize=7, ncol=3)
        paths.append(_save(fig, out / "phase_error.png"))

        from .gait.reference import PhaseTrajectory

        knee = PhaseTrajectory.from_normative("natural", joints=("knee",))
        window = (test.t >= test.t[0] + 2 * period) & (test.t < test.t[0] + 6 * period)
        fig, ax = plt.subplots(figsize=(9, 3.6))
        ax.plot(
            test.t[window],
            np.asarray(knee.angles(np.asarray(main.phase)[window]))[:, 0],
            label="driven by the estimated phase",
        )
        ref = np.nan_to_num(run.reference[window])
        ax.plot(test.t[window], np.asarray(knee.angles(ref))[:, 0], "k--", lw=1, label="driven by the reference phase")
        ax.set(
            xlabel="t (s)",
            ylabel="knee reference (deg)",
            title="Winter's knee pattern time-scaled by the phase (Fig. 7)",
        )
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / "phase_time_scaling.png"))
    return paths


def walk_figures(result, out: Path) -> list[Path]:
    """``cpgjax walk``: the stick diagram (Fig. 10) of two strides in steady state, the joint
    angles against the CPG's targets and the foot loads over three strides."""
    s = result.summary
    period = s["stride_period_s"]
    t = result.t
    start = min(10.0, max(t[-1] - 3 * period, 0.0))
    window = (t >= start) & (t < start + 2 * period)
    dt = t[1] - t[0]
    points = {k: v[window] for k, v in result.points.items()}
    step = s["step_length_m"]
    title = (
        f"MJX biped, CPG + PD: step length {step:.2f} m (paper: 0.63 m), {s['speed_m_s']:.2f} m/s"
        if step == step
        else "MJX biped, CPG + PD"
    )
    paths = [stick_diagram(points, step, out / "stick_diagram.png", every=max(1, round(0.06 / dt)), title=title)]

    window = (t >= start) & (t < start + 3 * period)
    q = result.qpos[window]
    measured = {
        "thigh": q[:, [3, 6]] - q[:, [2]],
        "knee": q[:, [4, 7]],
        "ankle": q[:, [5, 8]],
    }
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    for ax, (name, angle) in zip(axes, measured.items(), strict=False):
        for leg, color in ((0, "tab:blue"), (1, "tab:red")):
            ax.plot(t[window], np.rad2deg(angle[:, leg]), color=color, label=f"leg {'ab'[leg]}")
            ax.plot(t[window], np.rad2deg(result.targets[name][window, leg]), "--", color=color, lw=0.9)
        ax.set(ylabel=f"{name} (deg)")
    axes[0].set_title("Joint angles (solid) and the CPG's targets (dashed); thighs to the vertical")
    axes[0].legend(loc="upper right")
    axes[3].plot(t[window], result.load[window, 0], color="tab:blue")
    axes[3].plot(t[window], result.load[window, 1], color="tab:red")
    axes[3].set(ylabel="foot load (N)", xlabel="t (s)")
    paths.append(_save(fig, out / "joint_angles.png"))
    return paths


def robustness_figures(study, out: Path) -> list[Path]:
    """``cpgjax robustness``: fall rate against push magnitude, gait phase and direction per
    oscillator, the phase-magnitude map of the hybrid CPG, and recovery times."""
    s, res = study.summary, study.results
    force_edges, phase_edges = np.asarray(s["force_bins_n"]), np.asarray(s["phase_bins_rad"])
    by = s["by_oscillator"]

    def nan(v):
        return np.asarray([np.nan if x is None else x for x in v], float)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for oscillator, row in by.items():
        axes[0].plot((force_edges[:-1] + force_edges[1:]) / 2, nan(row["fall_rate_by_force"]), "o-", label=oscillator)
        axes[1].plot(
            100 * (phase_edges[:-1] + phase_edges[1:]) / (4 * np.pi),
            nan(row["fall_rate_by_phase"]),
            "o-",
            label=oscillator,
        )
        names = list(row["fall_rate_by_direction"])
        axes[2].plot(names, nan(row["fall_rate_by_direction"].values()), "o-", label=oscillator)
    axes[0].set(xlabel="push magnitude (N, over 0.1 s)", ylabel="fall rate", title="Fall rate by push magnitude")
    axes[1].set(xlabel="gait phase at the push (% of the stride, 0 = heel strike of leg b)", title="by gait phase")
    axes[2].set(xlabel="push direction (nearest)", title="by direction")
    for ax in axes:
        ax.set_ylim(-0.02, 1.02)
    axes[0].legend()
    paths = [_save(fig, out / "fall_rate_sweeps.png")]

    hybrid = res["oscillator"] == "hybrid"
    grid = np.full((len(force_edges) - 1, len(phase_edges) - 1), np.nan)
    fi = np.clip(np.digitize(res["push_force_n"][hybrid], force_edges) - 1, 0, grid.shape[0] - 1)
    pi = np.clip(np.digitize(res["push_phase_rad"][hybrid], phase_edges) - 1, 0, grid.shape[1] - 1)
    for a in range(grid.shape[0]):
        for b in range(grid.shape[1]):
            cell = res["fell"][hybrid][(fi == a) & (pi == b)]
            grid[a, b] = cell.mean() if cell.size else np.nan
    fig, (ax_map, ax_rec) = plt.subplots(1, 2, figsize=(12, 4.2))
    image = ax_map.imshow(
        grid,
        origin="lower",
        aspect="auto",
        vmin=0,
        vmax=1,
        cmap="magma_r",
        extent=(0, 100, force_edges[0], force_edges[-1]),
    )
    fig.colorbar(image, ax=ax_map, label="fall rate")
    ax_map.set(xlabel="gait phase at the push (% of the stride)", ylabel="push magnitude (N)", title="Hybrid CPG")
    for oscillator in by:
        rec = res["recovery_s"][(res["oscillator"] == oscillator) & np.isfinite(res["recovery_s"])]
        if rec.size:
            ax_rec.hist(rec, bins=30, histtype="step", label=oscillator)
    ax_rec.set(xlabel="recovery time after the push (s)", ylabel="rollouts", title="Return to the CPG's cycle")
    if ax_rec.get_legend_handles_labels()[0]:
        ax_rec.legend()
    paths.append(_save(fig, out / "fall_rate_map.png"))
    return paths
