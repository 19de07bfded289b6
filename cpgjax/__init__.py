"""cpgjax: central pattern generators of coupled nonlinear oscillators, in JAX."""

from . import design, network, oscillators, presets
from .design import DesignSpec, SwitchedSpec, balance, paper_design, retune
from .network import HybridNetwork, SwitchedNetwork, convert_units, vector_field
from .presets import paper_cpg, paper_cpg_spec, paper_initial_state
from .simulate import SimulationError, Status, Trajectory, integrate_fixed, network_step, rk4_step, simulate

__version__ = "0.1.0"

__all__ = [
    "DesignSpec",
    "HybridNetwork",
    "SimulationError",
    "Status",
    "SwitchedNetwork",
    "SwitchedSpec",
    "Trajectory",
    "balance",
    "convert_units",
    "design",
    "integrate_fixed",
    "network",
    "network_step",
    "oscillators",
    "paper_cpg",
    "paper_cpg_spec",
    "paper_design",
    "paper_initial_state",
    "presets",
    "retune",
    "rk4_step",
    "simulate",
    "vector_field",
]
