"""One process of test_sharding's two-process run: ``python multihost_worker.py ADDRESS ID OUT.npz``.

Joins the run (:func:`cpgjax.sharding.initialize`), finds the limit cycles of a batch of five
oscillators and the recovery of 13 perturbations of one of them on a mesh of every process's
devices, and saves what this process got back."""

import sys

from cpgjax.sharding import initialize

address, process_id, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
initialize(address, 2, process_id)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from cpgjax import limit_cycle as lc  # noqa: E402
from cpgjax.jobs.recovery import _oscillator  # noqa: E402
from cpgjax.sharding import batch_mesh, stack  # noqa: E402

mesh = batch_mesh()
systems = stack([_oscillator(d, d, 1.0) for d in (0.1, 0.2, 0.3, 0.5, 0.7)])
start = jnp.broadcast_to(jnp.asarray([[20.0], [0.0]]), (5, 2, 1))
cycles = lc.find_limit_cycle(systems, start, period=2 * np.pi, steps_per_period=64, mesh=mesh)
one, net = (jax.tree.map(lambda x: x[1], t) for t in (cycles, systems))
draw = lc.perturb(one, jax.random.PRNGKey(0), 13)
result = lc.recovery(net, one, draw.state, phase0=draw.phase, periods=5, mesh=mesh)
np.savez(
    out,
    devices=len(jax.devices()),
    local_devices=len(jax.local_devices()),
    cycle_status=np.asarray(cycles.status),
    cycle_period=np.asarray(cycles.period),
    time_periods=np.asarray(result.time_periods),
    phase=np.asarray(result.phase),
    final_distance=np.asarray(result.final_distance),
)
