"""Online gait-phase estimation from several cyclic sensors (Heliot & Espiau 2008).

- :mod:`~cpgjax.phase.sensor`: sensor models, the asymmetric van der Pol oscillator (eq. 2) fitted
  to a sensor's strides with the fitting engine, and their isochron maps.
- :mod:`~cpgjax.phase.observer`: the reduced-order observer (eq. 3) for any gain.
- :mod:`~cpgjax.phase.fusion`: the Kalman filter on (phase, frequency) (eqs. 4-7), the forced Hopf
  oscillator (eqs. 8-11) and the training statistics (Sigma_2 by regression along cycles).
- :mod:`~cpgjax.phase.estimator`: the online estimator, an ``(init, update)`` pair that jits and
  vmaps, its training stage, and its compiled real-time form.
- :mod:`~cpgjax.phase.baselines`: the estimators labs use, online and causal (the heel-strike
  timer, an EKF on (phase, phase rate) with learned measurement models, an adaptive-frequency
  Hopf oscillator, Righetti, Buchli & Ijspeert 2006), and the offline (non-causal)
  Hilbert-transform phase.
- :mod:`~cpgjax.phase.metrics`: phase errors in percent of the cycle, convergence, smoothness.
"""

from . import baselines, metrics
from .estimator import (
    Estimate,
    EstimatorState,
    PhaseEstimator,
    PhaseTrainingError,
    Realtime,
    SensorDroppedWarning,
    Training,
    cycle_starts,
    estimate,
    inline_cpu_dispatch,
    realtime,
    train_estimator,
)
from .fusion import HopfFusion, KalmanFusion, PhaseStatistics, phase_statistics
from .observer import observer_init, observer_state, observer_step
from .sensor import IsochronMap, SensorFit, SensorModel, cycle_templates, fit_sensors, isochron_map

__all__ = [
    "Estimate",
    "EstimatorState",
    "HopfFusion",
    "IsochronMap",
    "KalmanFusion",
    "PhaseEstimator",
    "PhaseStatistics",
    "PhaseTrainingError",
    "Realtime",
    "SensorFit",
    "SensorDroppedWarning",
    "SensorModel",
    "Training",
    "baselines",
    "cycle_starts",
    "cycle_templates",
    "estimate",
    "fit_sensors",
    "isochron_map",
    "metrics",
    "observer_init",
    "observer_state",
    "observer_step",
    "phase_statistics",
    "inline_cpu_dispatch",
    "realtime",
    "train_estimator",
]
