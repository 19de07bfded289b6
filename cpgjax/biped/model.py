"""The planar biped in MJCF (``biped.xml``), its layout, and randomised bodies for MJX batches.

The model is the paper's planar biped (Pina Filho & Dutra, Fig. 10: femur and tibia 0.37 m, foot
0.11 m) with a trunk, segment masses and inertias from Winter's anthropometric table (the XML's
header gives the derivation). Its degrees of freedom, in ``qpos`` order: the trunk's horizontal
and vertical position (m) and pitch (rad, forward lean positive), then per leg ``a`` and ``b`` the
hip (thigh flexion relative to the trunk), knee (flexion) and ankle (dorsiflexion), in radians.
Only the heel and toe spheres of the feet collide, with the floor; a touch sensor per foot reads
the normal load (N).

Settings chosen for MJX speed (``benchmarks/bench_biped.py --ablation`` measures them), each
checked for whether it changes who falls (``benchmarks/bench_biped_solver.py``, against MuJoCo's
defaults, :func:`default_settings`, in C MuJoCo, :func:`c_physics`):

* 4 sphere-plane contacts (heel and toe of each foot), selected by contype/conaffinity rather than
  meshes or capsule feet: sphere-plane is MJX's cheapest collision and one contact per geom
  (a capsule against the plane gives two); letting every capsule touch the floor (14 contact
  slots) runs at 0.67x and changes no outcome beyond the sampling error;
* pyramidal friction cones, condim 3 (planar walking needs no torsional or rolling friction);
  elliptic cones run at 0.83x;
* the Newton solver with 3 iterations and 6 line-search iterations. MJX runs every lane of a
  batch until the slowest has converged or the iterations run out, so each iteration costs the
  whole batch. 2 iterations ran 1.2x faster but changed the closed loop's falls beyond the
  sampling error on 1024 scenarios; at 3 they agree with MuJoCo's defaults (100 / 50
  iterations, elliptic cones, every geom colliding: 2 and 1 of the 1024 fell with one only);
* a 5 ms timestep (200 Hz, a real biped's control rate), semi-implicit Euler; joint armature
  0.02 kg m^2 keeps the explicit PD torques of the light feet stable at that step.

The shipped parameter sets were searched at 2 iterations (``searched.json``); the fall rates the
documentation reports are measured at the shipped settings.
"""

from __future__ import annotations

import copy
import functools
import hashlib
from collections.abc import Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, ArrayLike
from mujoco import mjx

__all__ = [
    "ANTHROPOMETRY",
    "BODY_MASS_KG",
    "JOINTS",
    "MODEL_XML",
    "BodyVariation",
    "c_physics",
    "DEFAULT_PARTS",
    "default_settings",
    "load_model",
    "fingerprint",
    "forward",
    "kinematics",
    "make_data",
    "put_model",
    "skeleton",
    "step",
    "vary",
]

MODEL_XML = Path(__file__).with_name("biped.xml")
BODY_MASS_KG = 50.0
#: Winter (2009) Table 4.1: segment mass / body mass, centre of mass / segment length (from the
#: proximal end), radius of gyration about the centre of mass / segment length; and the lengths (m).
ANTHROPOMETRY = {
    "trunk": {"mass": 0.678, "com": 0.626, "gyration": 0.496, "length": 0.435},
    "thigh": {"mass": 0.100, "com": 0.433, "gyration": 0.323, "length": 0.37},
    "shank": {"mass": 0.0465, "com": 0.433, "gyration": 0.302, "length": 0.37},
    "foot": {"mass": 0.0145, "com": 0.50, "gyration": 0.475, "length": 0.11},
}
#: the actuated joints, in ``ctrl`` order (and ``qpos[3:]``)
JOINTS = ("hip_a", "knee_a", "ankle_a", "hip_b", "knee_b", "ankle_b")
ROOT_X, ROOT_Z, PITCH = 0, 1, 2
TRUNK_BODY = 1
SEGMENTS = ("thigh", "shank", "foot")  # the bodies of each leg, in body order


def _broadcasting(fn):
    """``fn`` traced with NumPy's rank promotion allowed: MJX relies on it internally, and the
    test suite (and any caller) may set ``jax_numpy_rank_promotion="raise"`` for its own code."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.numpy_rank_promotion("allow"):
            return fn(*args, **kwargs)

    return wrapped


make_data = _broadcasting(mjx.make_data)
kinematics = _broadcasting(mjx.kinematics)
forward = _broadcasting(mjx.forward)
step = _broadcasting(mjx.step)


def load_model() -> mujoco.MjModel:
    """The biped as a C MuJoCo model (``biped.xml``)."""
    return mujoco.MjModel.from_xml_path(str(MODEL_XML))


def fingerprint() -> str:
    """``biped.xml``'s SHA-256 (hex): the body and the solver settings every rollout runs with.
    The robustness and search jobs record it, so that a rerun after the model or its solver changed
    is refused rather than mixed with results of the old one."""
    return hashlib.sha256(MODEL_XML.read_bytes()).hexdigest()


def put_model(model: mujoco.MjModel | None = None) -> mjx.Model:
    """The biped (or ``model``) on the default JAX device, as an MJX model."""
    return mjx.put_model(load_model() if model is None else model)


class BodyVariation(eqx.Module):
    """A body drawn around the nominal one: per-segment mass factors, a leg-length factor and the
    sole friction coefficient. Leaves are scalars, or carry a batch axis for a batch of bodies.

    ``mass``: factors ``(4,)`` on the trunk, thigh, shank and foot masses (both legs alike), each
    segment's inertia scaling with it; ``length``: factor on the femur, tibia and foot lengths,
    which moves the knees, ankles, soles and segment centres of mass and scales the leg inertias
    by its square; ``friction``: sliding friction of the soles.
    """

    mass: Array = eqx.field(converter=jnp.asarray, default=(1.0, 1.0, 1.0, 1.0))
    length: Array = eqx.field(converter=jnp.asarray, default=1.0)
    friction: Array = eqx.field(converter=jnp.asarray, default=1.0)

    def __check_init__(self):
        if self.mass.shape[-1:] != (4,):
            raise ValueError(f"BodyVariation: mass must have shape (..., 4), got {self.mass.shape}")


@functools.cache
def layout() -> dict[str, np.ndarray]:
    """Indices in the shipped model: the bodies of each leg segment (``"thigh"``, ... ``(2,)``, legs
    a, b), the sole spheres (``"sole"``: heel a, heel b, toe a, toe b), every body's parent."""
    model = load_model()
    ids = {s: np.asarray([model.body(f"{s}_{leg}").id for leg in "ab"]) for s in SEGMENTS}
    ids["sole"] = np.asarray([model.geom(f"{end}_{leg}").id for end in ("heel", "toe") for leg in "ab"])
    ids["parent"] = np.asarray(model.body_parentid)
    return ids


def vary(mx: mjx.Model, variation: BodyVariation) -> mjx.Model:
    """``mx`` (the shipped biped) with the body of ``variation`` (one body: vmap over a batch).

    Leg lengths scale the positions of the shank and foot bodies in their parents, of the leg
    segments' centres of mass and of the soles.
    """
    ids = layout()
    dtype = mx.body_mass.dtype
    mass_factor = jnp.ones(mx.nbody, dtype).at[TRUNK_BODY].set(variation.mass[0])
    length_factor = jnp.ones(mx.nbody, dtype)
    for i, segment in enumerate(SEGMENTS):
        mass_factor = mass_factor.at[ids[segment]].set(variation.mass[i + 1])
        length_factor = length_factor.at[ids[segment]].set(variation.length)
    # a body's own position (in its parent) scales with its parent's length: shanks and feet
    parent_length = length_factor[ids["parent"]]
    sole = ids["sole"]
    geom_pos = mx.geom_pos.at[sole].multiply(variation.length)
    geom_friction = mx.geom_friction.at[sole, 0].set(variation.friction)
    return mx.tree_replace(
        {
            "body_mass": mx.body_mass * mass_factor,
            "body_inertia": mx.body_inertia * (mass_factor * length_factor**2)[:, None],
            "body_ipos": mx.body_ipos * length_factor[:, None],
            "body_pos": mx.body_pos * parent_length[:, None],
            "geom_pos": geom_pos,
            "geom_friction": geom_friction,
        }
    )


def skeleton(mx: mjx.Model, qpos: ArrayLike) -> dict[str, Array]:
    """The stick figure of joint positions ``qpos`` ``(T, 9)``: (x, z) points in metres, ``(T, 2)``
    each, named as :class:`cpgjax.biped.kinematics.BipedPose` (``hip``, ``knee_a``, ``ankle_a``,
    ``toe_a``, ...) plus ``trunk`` (the top of the trunk)."""
    ids = layout()
    base = make_data(mx)
    top = np.asarray([0.0, 0.0, ANTHROPOMETRY["trunk"]["length"]])

    def frame(q):
        d = kinematics(mx, base.replace(qpos=q))
        points = {"hip": d.xpos[TRUNK_BODY], "trunk": d.xpos[TRUNK_BODY] + d.xmat[TRUNK_BODY] @ top}
        for i, leg in enumerate("ab"):
            points[f"knee_{leg}"] = d.xpos[ids["shank"][i]]
            points[f"ankle_{leg}"] = d.xpos[ids["foot"][i]]
            points[f"toe_{leg}"] = d.geom_xpos[ids["sole"][2 + i]]
        return {k: v[..., ::2] for k, v in points.items()}

    return jax.jit(jax.vmap(frame))(jnp.asarray(qpos))


#: the fields of the data that :func:`c_physics` steps in C MuJoCo and hands back (the rest of an
#: MJX data is left as it was: the walker reads only these)
C_FIELDS = ("qpos", "qvel", "qacc_warmstart", "sensordata", "xpos", "xipos", "subtree_com", "cvel")
#: the model fields :func:`vary` changes, set per lane in C
VARIED = ("body_mass", "body_inertia", "body_ipos", "body_pos", "geom_pos", "geom_friction")


def _subtree_matrix(m: mujoco.MjModel) -> np.ndarray:
    """``(nbody, nbody)``: row ``i`` is 1 on body ``i`` and its descendants, so that ``matrix @
    body_mass`` gives the subtree masses as MJX sums them at every step. C MuJoCo reads them from
    the model (``mj_setConst`` computed them for the nominal masses): a lane whose masses
    :func:`vary` changed needs them set, or its ``subtree_com`` is scaled by its mass ratio (0.5 m
    off after 5 m at +10 %) and its ``cvel`` taken about that wrong point."""
    matrix = np.eye(m.nbody)
    for b in range(m.nbody - 1, 0, -1):  # children come after their parents
        matrix[m.body_parentid[b]] += matrix[b]
    return matrix


def c_physics(m: mujoco.MjModel):
    """A physics step with the signature of :func:`step` that runs C MuJoCo's ``mj_step`` on ``m``
    (float64) instead of MJX, through :func:`jax.pure_callback`: each lane of a (vmapped) batch gets
    its own ``MjModel`` copy with that lane's varied body (:data:`VARIED`, and the subtree masses
    summed from it as MJX does), its state is set from
    the data (time, ``qpos``, ``qvel``, the solver's warm start, ``ctrl``, ``xfrc_applied``), and
    :data:`C_FIELDS` of the stepped data come back. Pass it as ``physics=`` to
    :func:`cpgjax.biped.walker.rollout` to run the same controller (CPG, feedback, measurements) on
    C MuJoCo: a replay of the closed loop, not of MJX's torques."""
    pool: dict[int, tuple[mujoco.MjModel, mujoco.MjData]] = {}
    subtree = _subtree_matrix(m)

    def lane(i: int):
        if i not in pool:
            mi = copy.copy(m)
            pool[i] = (mi, mujoco.MjData(mi))
        return pool[i]

    def host(time, qpos, qvel, warm, ctrl, xfrc, *varied):
        batch = np.shape(time)
        n = int(np.prod(batch, dtype=int))
        flat = [
            np.asarray(x, np.float64).reshape((n,) + np.shape(x)[len(batch) :])
            for x in (time, qpos, qvel, warm, ctrl, xfrc)
        ]
        varied = [np.asarray(v, np.float64).reshape((n,) + np.shape(v)[len(batch) :]) for v in varied]
        outs = {k: [] for k in C_FIELDS}
        for i in range(n):
            mi, d = lane(i)
            for name, values in zip(VARIED, varied, strict=True):
                getattr(mi, name)[:] = values[i]
            mi.body_subtreemass[:] = subtree @ mi.body_mass
            d.time = flat[0][i]
            d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.ctrl[:] = flat[1][i], flat[2][i], flat[3][i], flat[4][i]
            d.xfrc_applied[:] = flat[5][i]
            mujoco.mj_step(mi, d)
            for k in C_FIELDS:
                outs[k].append(np.array(getattr(d, k)))
        return tuple(np.stack(outs[k]).reshape(batch + outs[k][0].shape).astype(np.float32) for k in C_FIELDS)

    def physics(mx: mjx.Model, data: mjx.Data) -> mjx.Data:
        shapes = tuple(jax.ShapeDtypeStruct(jnp.shape(getattr(data, k)), jnp.float32) for k in C_FIELDS)
        args = (data.time, data.qpos, data.qvel, data.qacc_warmstart, data.ctrl, data.xfrc_applied)
        out = jax.pure_callback(host, shapes, *args, *(getattr(mx, k) for k in VARIED), vmap_method="broadcast_all")
        return data.replace(**dict(zip(C_FIELDS, out, strict=True)), time=data.time + m.opt.timestep)

    return physics


#: the three ways the shipped settings depart from MuJoCo's defaults (module docstring)
DEFAULT_PARTS = ("solver", "cones", "contacts")


def default_settings(m: mujoco.MjModel | None = None, parts: Sequence[str] = DEFAULT_PARTS) -> mujoco.MjModel:
    """The biped (or ``m``) at MuJoCo's solver defaults, as the solver check compares. ``parts``
    picks which of :data:`DEFAULT_PARTS` to restore, the others staying as shipped (to find which
    one moves an outcome): ``"solver"``, Newton with 100 iterations and 50 line-search iterations;
    ``"cones"``, elliptic friction cones; ``"contacts"``, every geom of the legs colliding with the
    floor (the capsules too, not only the sole spheres)."""
    unknown = [p for p in parts if p not in DEFAULT_PARTS]
    if unknown:
        raise ValueError(f"default_settings: unknown parts {unknown}; choose from {DEFAULT_PARTS}")
    m = copy.copy(load_model() if m is None else m)
    if "solver" in parts:
        m.opt.iterations, m.opt.ls_iterations = 100, 50
        m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    if "cones" in parts:
        m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    if "contacts" in parts:
        capsules = m.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
        m.geom_contype[capsules] = 1
    return m
