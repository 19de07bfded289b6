"""Batches split over devices (cpgjax.sharding): padding, equality with the single-device run, the
batch entry points, the command-line options, and a two-process (multi-host) run on CPU.

conftest.py gives the suite 8 CPU devices (``--xla_force_host_platform_device_count=8``)."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import fit as F
from cpgjax import limit_cycle as lc
from cpgjax.cli import main
from cpgjax.jobs.recovery import _oscillator
from cpgjax.sharding import BATCH, batch_mesh, map_batch, stack

pytestmark = pytest.mark.multidevice

WORKER = Path(__file__).with_name("multihost_worker.py")


@pytest.fixture(scope="module")
def mesh():
    assert len(jax.devices()) == 8, "conftest.py should give the suite 8 CPU devices"
    return batch_mesh()


def lanewise(x, scale):
    """A lane-wise function with a loop whose length depends on the lane (like a vmapped solver)."""

    def body(carry):
        value, k = carry
        return value * scale + jnp.sin(value), k + 1

    value, steps = jax.vmap(lambda v: jax.lax.while_loop(lambda c: c[1] < 3 + jnp.abs(v[0]) % 5, body, (v, 0)))(x)
    return {"value": value, "steps": steps}


@pytest.mark.parametrize("n", [3, 8, 13])
def test_map_batch_equals_the_unsharded_call_and_drops_the_padding(mesh, n):
    x = jnp.asarray(np.random.default_rng(n).normal(size=(n, 2)) * 4, jnp.float32)
    scale = jnp.float32(0.9)
    alone = lanewise(x, scale)
    for run in (
        lambda x: map_batch(lanewise, mesh, x, scale, in_axes=(0, None)),
        jax.jit(lambda x: map_batch(lanewise, mesh, x, scale, in_axes=(0, None))),
    ):
        split = run(x)
        assert split["value"].shape == (n, 2) and split["steps"].shape == (n,)  # no padded lanes
        np.testing.assert_array_equal(np.asarray(split["steps"]), np.asarray(alone["steps"]))
        np.testing.assert_allclose(np.asarray(split["value"]), np.asarray(alone["value"]), rtol=1e-6)
        assert split["value"].sharding.is_fully_replicated  # every process can read it
        # a reduction over the result sees exactly the n lanes
        assert float(jnp.sum(split["steps"])) == float(jnp.sum(alone["steps"]))
    assert map_batch(lanewise, None, x, scale, in_axes=(0, None))["value"].shape == (n, 2)


def test_stack_equals_jnp_stack_leaf_by_leaf():
    lanes = [
        {"a": jnp.full((2, 3), float(i), jnp.float32), "b": np.arange(3) + i, "c": 0.5 * i, "d": np.float32(i)}
        for i in range(5)
    ]
    batch, reference = stack(lanes), jax.tree.map(lambda *xs: jnp.stack(xs), *lanes)
    assert jax.tree.structure(batch) == jax.tree.structure(reference)
    for got, want in zip(jax.tree.leaves(batch), jax.tree.leaves(reference), strict=True):
        assert isinstance(got, jax.Array) and got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_map_batch_and_batch_mesh_refuse_bad_input(mesh):
    with pytest.raises(ValueError, match=r"same leading axis; got shapes \[\(3,\), \(4,\)\]"):
        map_batch(lambda a, b: a + b[:3], mesh, jnp.zeros(3), jnp.zeros(4))
    with pytest.raises(ValueError, match="in_axes=1 must be 0 or None"):
        map_batch(lambda a: a, mesh, jnp.zeros(3), in_axes=1)
    with pytest.raises(ValueError, match="the batch is empty"):
        map_batch(lambda a: a, mesh, jnp.zeros((0, 2)))
    grid = jax.sharding.Mesh(np.asarray(jax.devices()).reshape(2, 4), ("a", BATCH))
    with pytest.raises(ValueError, match=r"one-dimensional mesh over 'batch'"):
        map_batch(lambda a: a, grid, jnp.zeros(3))
    assert batch_mesh(3).devices.tolist() == jax.devices()[:3] and mesh.size == 8
    with pytest.raises(ValueError, match="devices=9; this run has 8"):
        batch_mesh(9)


@pytest.fixture(scope="module")
def oscillators():
    """Five hybrid oscillators of different damping, their limit cycles found one batch at a time."""
    systems = stack([_oscillator(d, d, 1.0) for d in (0.1, 0.2, 0.3, 0.5, 0.7)])
    start = jnp.broadcast_to(jnp.asarray([[20.0], [0.0]]), (5, 2, 1))
    return systems, lambda mesh: lc.find_limit_cycle(systems, start, period=2 * np.pi, steps_per_period=64, mesh=mesh)


def assert_trees_close(a, b, rtol=1e-5, atol=1e-6):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.shape == y.shape
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=rtol, atol=atol, equal_nan=True)


@pytest.mark.xdist_group("oscillators")  # one worker finds their cycles
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_sharded_limit_cycles_and_recovery_equal_the_single_device_run(mesh, oscillators):
    systems, find = oscillators
    alone, split = find(None), find(mesh)
    np.testing.assert_array_equal(np.asarray(split.status), np.asarray(alone.status))
    assert_trees_close(alone, split)
    # one cycle, 13 perturbed lanes (not a multiple of 8)
    one, net = (jax.tree.map(lambda x: x[1], t) for t in (alone, systems))
    draw = lc.perturb(one, jax.random.PRNGKey(0), 13)
    runs = [
        lc.recovery(net, one, draw.state, phase0=draw.phase, periods=5, keep_distance=True, mesh=m)
        for m in (None, mesh)
    ]
    assert runs[1].distance.shape == (81, 13)
    assert_trees_close(*runs)
    # a batch of cycles, one per lane
    lanes = lc.recovery(systems, alone, alone.state * 1.2, periods=5, mesh=mesh)
    assert_trees_close(lc.recovery(systems, alone, alone.state * 1.2, periods=5), lanes)
    with pytest.raises(ValueError, match="a mesh splits a batch"):
        lc.find_limit_cycle(net, alone.state[1], period=2 * np.pi, mesh=mesh)


@pytest.mark.xdist_group("fit_batch")  # with test_fit's batch test: its one-device compile
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_sharded_batch_fit_equals_the_single_device_fit(mesh):
    from test_fit import SMALL, sine_target

    targets = [sine_target(k, 20.0 - 4 * i, 3.0 - i, 1.0 + 0.1 * i, 2.0) for i, k in enumerate("abc")]
    models = [F.extended_model(t, harmonics=2) for t in targets]
    broken = eqx.tree_at(lambda n: n.Omega, models[2].network, models[2].network.Omega * 1e4)
    models[2] = type(models[2])(**{**models[2].__dict__, "network": broken})
    alone, split = (F.fit(models, targets, config=SMALL, mesh=m) for m in (None, mesh))
    np.testing.assert_array_equal(split.status, alone.status)
    np.testing.assert_array_equal(split.iterations, alone.iterations)
    assert alone.status[2] != F.FitStatus.CONVERGED and np.all(np.isfinite(alone.rms_deg[:2]))
    np.testing.assert_allclose(split.design_rms_deg, alone.design_rms_deg, rtol=1e-5, atol=1e-6)
    # the backward pass recomputes each RK4 step (FitConfig.remat), which the partitioner fuses
    # otherwise than the one-device compiler: float32 rounding, grown over 40 Adam steps to 2e-3
    # of a 0.03 deg residual (CPU, JAX 0.10)
    for key in ("rms_deg", "loss", "y0", "period", "history"):
        np.testing.assert_allclose(getattr(split, key), getattr(alone, key), rtol=5e-3, atol=1e-4, err_msg=key)


def test_the_batch_commands_check_their_device_options(capsys):
    for argv, message in (
        (["--devices", "9"], "--devices must be in 1..8"),
        (["--coordinator", "localhost:1234"], "need --distributed"),
        (["--distributed", "--devices", "2"], "a --distributed run uses every device"),
    ):
        with pytest.raises(SystemExit):
            main(["recovery", *argv])
        assert message in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.xdist_group("oscillators")  # one worker finds their cycles
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_two_processes_with_four_devices_each_equal_one_process(tmp_path, oscillators):
    """jax.distributed on CPU: two processes, one mesh of their 8 devices, the same result."""
    systems, find = oscillators
    alone = find(None)
    one, net = (jax.tree.map(lambda x: x[1], t) for t in (alone, systems))
    draw = lc.perturb(one, jax.random.PRNGKey(0), 13)
    expected = lc.recovery(net, one, draw.state, phase0=draw.phase, periods=5)
    address = f"127.0.0.1:{_free_port()}"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    procs = [
        subprocess.Popen(
            [sys.executable, str(WORKER), address, str(i), str(tmp_path / f"process{i}.npz")],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    logs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(logs)
    for i in range(2):
        got = np.load(tmp_path / f"process{i}.npz")
        assert int(got["devices"]) == 8 and int(got["local_devices"]) == 4
        np.testing.assert_array_equal(got["cycle_status"], np.asarray(alone.status))
        np.testing.assert_allclose(got["cycle_period"], np.asarray(alone.period), rtol=1e-5)
        for key in ("time_periods", "phase", "final_distance"):
            np.testing.assert_allclose(got[key], np.asarray(getattr(expected, key)), rtol=1e-5, atol=1e-6)
