"""cpgjax: central pattern generators of coupled nonlinear oscillators, in JAX."""

__version__ = "0.1.0"

from . import limit_cycle, network, oscillators, presets  # noqa: E402
from .design import (  # noqa: E402
    Balance,
    DesignSpec,
    DesignStatus,
    SwitchedSpec,
    balance,
    design,
    paper_design,
    retune,
    target_trajectory,
)
from .limit_cycle import CycleStatus, Field, LimitCycle, find_limit_cycle  # noqa: E402
from .network import HybridNetwork, SwitchedNetwork, convert_units, vector_field  # noqa: E402
from .presets import paper_cpg, paper_cpg_spec, paper_initial_state  # noqa: E402
from .simulate import (  # noqa: E402
    SimulationError,
    Status,
    Trajectory,
    integrate_fixed,
    network_step,
    rk4_step,
    simulate,
)

__all__ = [
    "Balance",
    "CycleStatus",
    "DesignSpec",
    "DesignStatus",
    "Field",
    "HybridNetwork",
    "LimitCycle",
    "SimulationError",
    "Status",
    "SwitchedNetwork",
    "SwitchedSpec",
    "Trajectory",
    "balance",
    "convert_units",
    "design",
    "find_limit_cycle",
    "integrate_fixed",
    "limit_cycle",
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
    "target_trajectory",
    "vector_field",
]
