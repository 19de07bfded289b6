"""Batch work across devices and hosts: a one-dimensional device mesh and the one function that
splits a batch over it.

Every batch entry point of the toolkit (:func:`cpgjax.fit.fit` and :func:`~cpgjax.fit.minimise`,
:func:`cpgjax.find_limit_cycle`, :func:`cpgjax.limit_cycle.recovery`,
:func:`cpgjax.biped.walker.rollout`, :func:`cpgjax.biped.optimise.evaluate`) takes ``mesh=``, a
:class:`jax.sharding.Mesh` with the one axis :data:`BATCH` (:func:`batch_mesh`), and runs its
lanes through :func:`map_batch`: the batch is padded to a multiple of the mesh's size by
repeating its last lane, laid out over the devices with a :class:`~jax.sharding.NamedSharding`,
and the padding is dropped before anything is returned. The lanes never talk to each other, so a
sharded run computes what the single-device run computes; only the compiler's choice of loops for
the smaller per-device shapes may round differently, in the last bit.

(:func:`jax.shard_map` would make that per-device program explicit, but lineax's and
optimistix's linear solves, inside the shooting of :func:`~cpgjax.find_limit_cycle`, do not trace
under it in JAX 0.10; the partitioner needs nothing from the code it splits.)

Several hosts: start one process per host with :func:`initialize` (``jax.distributed``); the mesh
of :func:`batch_mesh` then spans every host's devices. Each process builds the same inputs (the
batch is a deterministic function of its seed and settings) and every process gets the whole
result back: :func:`map_batch` returns it replicated on every device.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["BATCH", "agree", "batch_mesh", "initialize", "map_batch", "stack"]

#: the name of the batch axis of :func:`batch_mesh`'s meshes
BATCH = "batch"


def stack(trees: Sequence):
    """The lanes ``trees`` (pytrees of one structure, concrete arrays or numbers) as one batch: each
    leaf stacked along a new leading axis. Stacked on the host, then moved to the device once per
    leaf: ``jnp.stack`` of a thousand lanes compiles a thousand-operand concatenation (10 s on the
    CPU for a fit's networks) and, on a GPU, moves every lane's leaves one by one."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *trees)


def batch_mesh(devices: int | Sequence[jax.Device] | None = None) -> Mesh:
    """A one-dimensional mesh (axis :data:`BATCH`) over ``devices``: every device of every process
    (``jax.devices()``) by default, the first ``devices`` of them for an int, or the given list."""
    every = jax.devices()
    if devices is None:
        chosen = every
    elif isinstance(devices, int):
        if not 1 <= devices <= len(every):
            raise ValueError(f"batch_mesh: devices={devices}; this run has {len(every)} ({every[0].platform})")
        chosen = every[:devices]
    else:
        chosen = list(devices)
        if not chosen:
            raise ValueError("batch_mesh: devices is an empty list")
    return Mesh(np.asarray(chosen), (BATCH,))


def initialize(
    coordinator_address: str | None = None, num_processes: int | None = None, process_id: int | None = None
) -> None:
    """Join a multi-host run: :func:`jax.distributed.initialize` with the given coordinator
    (``host:port`` of process 0), number of processes and this process's index, or, with none
    given, whatever a cluster's scheduler says (SLURM, Open MPI, Kubernetes; see JAX's
    documentation). CPU processes talk through Gloo. Call it before any other JAX work."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address, num_processes, process_id)


def agree(values: np.ndarray) -> np.ndarray:
    """Process 0's ``values`` on every process of a multi-host run (the same shape on each), e.g.
    the work a resumed job has left, so that every process runs the same batches; ``values``
    itself in a one-process run."""
    if jax.process_count() == 1:
        return np.asarray(values)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(values)))


def _lanes(lanes) -> int:
    sizes = {x.shape[0] for x in jax.tree.leaves(lanes)}
    if len(sizes) != 1:
        shapes = [x.shape for x in jax.tree.leaves(lanes)]
        raise ValueError(
            f"map_batch: every array of the batched arguments needs the same leading axis; got shapes {shapes}"
        )
    (n,) = sizes
    if n == 0:
        raise ValueError("map_batch: the batch is empty")
    return n


def _has_lanes(x) -> bool:
    return eqx.is_array(x) and x.ndim > 0


def map_batch(fn: Callable, mesh: Mesh | None, *args, in_axes: int | None | Sequence[int | None] = 0):
    """``fn(*args)``, with the batch split over ``mesh``'s devices.

    ``in_axes`` says, per argument (or for all of them), whether it is batched (``0``) or given
    whole to every device (``None``), as for :func:`jax.vmap`. In a batched argument every array
    of one or more dimensions leads with the batch axis (all of one length ``n``); its
    zero-dimensional arrays are shared. ``fn`` must treat lanes independently and return a pytree
    whose arrays all lead with the batch axis.

    With ``mesh=None`` this is ``fn(*args)`` on the default device. Otherwise the batch is padded
    to a multiple of the mesh's size by repeating lane ``n - 1`` and laid out over the devices
    (``with_sharding_constraint``), so that the compiler's partitioner gives each device its share
    of every lane-wise operation, and the result (lanes ``0 .. n - 1`` only) comes back
    replicated on every device of the mesh, so that every process of a multi-host run can read
    it. Jitted, and works inside ``jit``."""
    if mesh is None:
        return fn(*args)
    if mesh.axis_names != (BATCH,):
        raise ValueError(f"map_batch: needs a one-dimensional mesh over {BATCH!r} (batch_mesh), got {mesh.axis_names}")
    axes = tuple(in_axes) if isinstance(in_axes, Sequence) else (in_axes,) * len(args)
    if len(axes) != len(args) or any(a not in (0, None) for a in axes):
        raise ValueError(f"map_batch: in_axes={in_axes} must be 0 or None, or one of them per argument ({len(args)})")
    return _split(fn, mesh, args, axes)


@eqx.filter_jit
def _split(fn: Callable, mesh: Mesh, args: tuple, axes: tuple):
    parts = [eqx.partition(a, _has_lanes if axis == 0 else lambda _: False) for a, axis in zip(args, axes, strict=True)]
    lanes = [part for part, _ in parts]
    n = _lanes(lanes)
    pad = -n % mesh.size
    if pad:
        lanes = jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), lanes)
    batch, whole = NamedSharding(mesh, PartitionSpec(BATCH)), NamedSharding(mesh, PartitionSpec())
    lanes = jax.lax.with_sharding_constraint(lanes, batch)
    common = eqx.filter_shard([rest for _, rest in parts], whole)
    result = fn(*eqx.combine(lanes, common))
    arrays, static = eqx.partition(result, eqx.is_array)
    arrays = jax.lax.with_sharding_constraint(arrays, batch)
    arrays = jax.tree.map(lambda x: x[:n], arrays)
    return eqx.combine(jax.lax.with_sharding_constraint(arrays, whole), static)
