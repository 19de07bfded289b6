"""The paper's 3-oscillator CPG, Pina Filho & Dutra eqs. (17)-(22) with Tables 1 and 2.

Oscillators, in order: ``theta3`` (knee of one leg, ratio 2), ``theta9`` (hip, ratio 1),
``theta12`` (knee of the other leg, ratio 2). Angles in degrees, omega = 1 rad/s by default.
Table 2 gives one target set per half of the hip cycle; the first (``0 < omega t <= pi``) is where
the hip velocity of ``theta9 = A9 cos(omega t)`` is negative, so the CPG is a
:class:`~cpgjax.network.SwitchedNetwork` scheduled by the sign of the hip velocity.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .design import DesignSpec, SwitchedSpec, design, paper_couplings
from .network import SwitchedNetwork

__all__ = [
    "BASES",
    "OSCILLATORS",
    "PAPER_NAMES",
    "TABLE_1",
    "TABLE_2",
    "dampings",
    "paper_cpg",
    "paper_cpg_spec",
    "paper_initial_state",
]

PAPER_NAMES = ("theta3", "theta9", "theta12")
HIP = 1

#: Table 1: couplings, eps and delta.
TABLE_1 = {
    "c3_9": 0.001,
    "c9_3": 0.001,
    "c3_12": 0.1,
    "c12_3": 0.1,
    "c9_12": 0.001,
    "c12_9": 0.001,
    "eps": (0.01, 0.1, 0.01),
    "delta": (0.01, 0.1, 0.01),
}

#: Table 2: amplitudes and offsets (degrees) per half of the hip cycle, order theta3, theta9, theta12.
TABLE_2 = {
    "half_1": {"amplitude": (-29.0, 50.0, 10.0), "offset": (32.0, 0.0, -13.0)},
    "half_2": {"amplitude": (-10.0, 50.0, 29.0), "offset": (13.0, 0.0, -32.0)},
}


def paper_cpg_spec(omega: float = 1.0, table_1: dict = TABLE_1, table_2: dict = TABLE_2) -> SwitchedSpec:
    """The design targets of the paper's CPG: eqs. (20)-(22) with Tables 1-2 at ``omega`` rad/s.

    Other tables of the same layout give other targets; a half of ``table_2`` may also give
    ``"phase"`` (radians, per oscillator; default zero)."""
    c_velocity, c_product = paper_couplings(**{k: v for k, v in table_1.items() if k.startswith("c")})

    def half(key: str) -> DesignSpec:
        return DesignSpec(
            amplitude=table_2[key]["amplitude"],
            offset=table_2[key]["offset"],
            phase=table_2[key].get("phase"),
            eps=table_1["eps"],
            delta=table_1["delta"],
            ratio=(2, 1, 2),
            omega=omega,
            c_velocity=c_velocity,
            c_product=c_product,
            names=PAPER_NAMES,
            unit="deg",
        )

    return SwitchedSpec(negative=half("half_1"), positive=half("half_2"), signal_index=HIP)


#: the oscillator families compared with the hybrid one (Pina Filho & Dutra, section 6)
OSCILLATORS = ("hybrid", "vdp", "rayleigh")
#: how a van der Pol or Rayleigh oscillator's damping matches a hybrid's (eps, delta):
#: ``same_eps`` keeps the hybrid's eps (van der Pol) or delta (Rayleigh), ``equal_total_damping``
#: gives it eps + delta
BASES = ("same_eps", "equal_total_damping")


def dampings(oscillator: str, basis: str, eps, delta) -> tuple:
    """(eps, delta) of an oscillator of family ``oscillator`` compared with a hybrid of (eps, delta)."""
    if oscillator not in OSCILLATORS or basis not in BASES:
        raise ValueError(f"dampings: oscillator {oscillator!r} must be in {OSCILLATORS} and basis {basis!r} in {BASES}")
    total = basis == "equal_total_damping"
    if oscillator == "hybrid":
        return eps, delta
    if oscillator == "vdp":
        return (np.add(eps, delta) if total else eps), np.zeros_like(delta)
    return np.zeros_like(eps), (np.add(eps, delta) if total else delta)


def paper_cpg(omega: float = 1.0, oscillator: str = "hybrid", basis: str = "same_eps") -> SwitchedNetwork:
    """The paper's switched 3-oscillator CPG (eqs. 17-19), designed by harmonic balance; with
    ``oscillator="vdp"`` or ``"rayleigh"``, the same CPG built from that family instead, damped as
    ``basis`` says (:func:`dampings`)."""
    eps, delta = dampings(oscillator, basis, np.asarray(TABLE_1["eps"]), np.asarray(TABLE_1["delta"]))
    table = dict(TABLE_1, eps=tuple(map(float, eps)), delta=tuple(map(float, delta)))
    return design(paper_cpg_spec(omega, table_1=table))


def paper_initial_state() -> jnp.ndarray:
    """The target state at ``omega t = 0`` (eqs. 20-22, first half of Table 2), shape ``(2, 3)``:
    theta = (3, 50, -3) deg and zero velocities, for every omega."""
    half = TABLE_2["half_1"]
    theta = jnp.asarray(half["offset"]) + jnp.asarray(half["amplitude"])
    return jnp.stack([theta, jnp.zeros_like(theta)])
