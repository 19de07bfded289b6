"""The phase estimator of the entrainment pathway (b), trained on the biped's own open-loop walk.

Heliot & Espiau close the loop by forcing a CPG with the gait phase that an online estimator reads
from the walker's sensors. Here the walker is the MJX biped: :func:`training_walk` rolls out the
nominal open-loop walker (:func:`cpgjax.biped.walker.default_walker`, no feedback) and records,
at every 5 ms step, the sensors of :func:`cpgjax.biped.walker.sensors` (foot loads, leg a's thigh
inclination) and the CPG's phase. :func:`train` trains a :class:`cpgjax.phase.PhaseEstimator` on
that recording after the first ``SETTLE_S`` seconds (Kalman fusion; the reference events are the
CPG's phase-zero crossings, so the estimated phase is the CPG phase that the body's sensors show
in the nominal walk, and the coupling term is zero on average there). The training checks each
sensor's fit and drops those whose model does not hold (the shipped estimator reads leg a's
load and thigh: leg b's load was dropped, its model's period 22 % off the strides').

Training takes minutes on a CPU (one MJX compile and the sensor fits), so the package ships the
result: :func:`estimator` loads ``entrain_estimator.pkl`` (and :func:`recording` the walk it was
trained on, ``entrain_walk.npz``). ``python -m cpgjax.biped.feedback`` trains and writes both
again; the tests check that training on the shipped recording gives the shipped estimator, so that
a change to the training cannot leave a stale one behind.
"""

from __future__ import annotations

import functools
import hashlib
import pickle
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..phase import PhaseEstimator, train_estimator
from . import model
from . import walker as W

__all__ = [
    "ESTIMATOR_FILE",
    "RECORDING_FILE",
    "estimator",
    "fingerprint",
    "recording",
    "samples",
    "train",
    "training_walk",
]

ESTIMATOR_FILE = Path(__file__).with_name("entrain_estimator.pkl")
RECORDING_FILE = Path(__file__).with_name("entrain_walk.npz")
TRAINING_S = 14.0


def training_walk(mx=None, walker: W.Walker | None = None, duration_s: float = TRAINING_S) -> dict[str, np.ndarray]:
    """The open-loop walk (no feedback) of ``walker`` (default: the nominal one), every step: ``t``
    (s), ``samples`` ``(T, 3)`` (:data:`cpgjax.biped.walker.SENSORS`), ``cpg_phase`` (rad) and
    ``fell``."""
    mx = model.put_model() if mx is None else mx
    base = W.with_controller(W.default_walker() if walker is None else walker, "open")
    n_steps = round(duration_s / float(mx.opt.timestep))

    @jax.jit
    def run(w):
        state, trace = W.rollout(mx, w, n_steps, save_every=1)
        thigh = trace.qpos[:, 3] - trace.qpos[:, 2]
        phase = jax.vmap(lambda y: W.gait_phase(y, w.omega))(trace.cpg)
        return trace.t, jnp.column_stack([trace.load, thigh]), phase, state.fell

    t, samples, phase, fell = (np.asarray(x) for x in run(base))
    return {"t": t, "samples": samples, "cpg_phase": phase, "fell": np.asarray(bool(fell))}


def phase_zero_times(t: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """The times (s) at which ``phase`` (rad, increasing mod 2 pi) wraps through zero, linearly
    interpolated between samples."""
    wrapped = np.flatnonzero(np.diff(phase) < -np.pi)
    before, after = phase[wrapped] - 2 * np.pi, phase[wrapped + 1]
    return t[wrapped] + (t[wrapped + 1] - t[wrapped]) * (-before / (after - before))


def train(walk: dict[str, np.ndarray] | None = None) -> PhaseEstimator:
    """The estimator trained on ``walk`` (:func:`training_walk` by default) after ``SETTLE_S``."""
    walk = training_walk() if walk is None else walk
    if bool(walk["fell"]):
        raise ValueError("train: the training walk fell; the estimator needs a steady gait")
    t, samples = walk["t"], walk["samples"]
    use = t >= W.SETTLE_S
    events = phase_zero_times(t, walk["cpg_phase"])
    est, _ = train_estimator(t[use], samples[use], W.SENSORS, events=events[events >= W.SETTLE_S])
    return est


@functools.cache
def estimator() -> PhaseEstimator:
    """The shipped estimator (module docstring), its arrays on the default device."""
    with ESTIMATOR_FILE.open("rb") as f:
        est = pickle.load(f)
    return jax.tree.map(jnp.asarray, est)


@functools.cache
def fingerprint() -> str:
    """The shipped estimator file's SHA-256 (hex). The jobs whose controllers entrain record it, so
    that a rerun after the estimator is retrained is refused rather than mixed with old results."""
    return hashlib.sha256(ESTIMATOR_FILE.read_bytes()).hexdigest()


def samples(est: PhaseEstimator, walk: dict[str, np.ndarray]) -> np.ndarray:
    """The columns of ``walk["samples"]`` that ``est`` reads (training may drop sensors)."""
    return walk["samples"][:, [W.SENSORS.index(n) for n in est.names]]


def recording() -> dict[str, np.ndarray]:
    """The open-loop walk the shipped estimator was trained on (:func:`training_walk`'s keys)."""
    with np.load(RECORDING_FILE) as f:
        return {k: f[k] for k in f.files}


def _write() -> None:
    walk = training_walk()
    np.savez_compressed(RECORDING_FILE, **walk)
    est = jax.tree.map(np.asarray, train(walk))
    with ESTIMATOR_FILE.open("wb") as f:
        pickle.dump(est, f)
    print(f"wrote {RECORDING_FILE} and {ESTIMATOR_FILE}")


if __name__ == "__main__":
    _write()
