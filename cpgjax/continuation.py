"""Continuation of periodic orbits: branches of limit cycles, their bifurcations, Hopf points.

:func:`continue_cycle` follows a limit cycle (a :class:`~cpgjax.limit_cycle.LimitCycle` of
:func:`~cpgjax.limit_cycle.find_limit_cycle`, or a Hopf point of :func:`find_hopf`) as one
parameter moves, by pseudo-arclength continuation (Keller 1977) of the shooting formulation of
:mod:`cpgjax.limit_cycle`. The unknowns are ``u = (state on the section, period T, parameter p)``
(``d + 1`` numbers: the section coordinate is held at its value), scaled by the start's
half-range per component, period and parameter scale; the ``d`` equations are
``(flow_T(state; p) - state) / scale = 0`` with the same RK4 flow as
:func:`~cpgjax.limit_cycle.find_limit_cycle`. Every step predicts ``u + h t`` along the unit
tangent ``t`` (the null vector of the Jacobian) and corrects with a Newton solve (optimistix) of
the equations plus ``t . (u - u_pred) = 0``. The step ``h`` grows after easy corrections and halves
after failed ones; the run ends at a parameter bound, after ``max_points`` points, or when the
step falls below ``min_step`` (the branch is lost), each last point saying which
(:class:`BranchStatus`).

Along the branch the nontrivial Floquet multipliers are the eigenvalues of the derivative of the
Poincare map, ``(M - f m_k^T / f_k)`` on the free components (``M`` the monodromy matrix, ``f``
the derivative of the flow in ``T``, ``m_k`` the section row of ``M``): exactly ``d - 1`` of them,
with no trivial multiplier to pick out. The test functions of the bifurcations of cycles are

* fold of cycles: the parameter component of the tangent, ``dp/ds``, changes sign (a real
  multiplier crosses +1);
* period doubling: ``det(DP + I)`` changes sign (a real multiplier crosses -1);
* torus (Neimark-Sacker): ``prod_{i<j} (mu_i mu_j - 1)`` changes sign while the number of complex
  multipliers outside the unit circle changes (the product alone also vanishes at neutral
  saddles, which the count excludes);

and :func:`locate` finds each zero by bisection in the arclength between the two points that
bracket it, correcting a point at every bisection step. :func:`find_hopf` finds Hopf points of
equilibria (a complex pair of eigenvalues of the Jacobian crossing the imaginary axis) by
bisection in the parameter, and :func:`continue_cycle` starts a branch of cycles from one.

The parameter is any scalar leaf of the system, selected like :func:`equinox.tree_at`: a
function ``lambda system: system.params.mu``, a path ``"negative.Omega[0]"`` (attributes and one
index), or several paths separated by commas that all take the same value
(``"Omega[0],Omega[2]"`` detunes both knees of the paper's CPG). A leading batch axis on the
system (and on the cycle) continues one branch per lane, vmapped, and ``mesh=`` splits the lanes
over devices as the other batch entry points do.

Switched networks: the RK4 step of :mod:`cpgjax.simulate` locates the switch inside the step, so
the flow is a differentiable function of the state, the period and the parameters, with the
saltation matrices in its derivative; continuation works on the switched network as on a smooth
one, provided the cycle crosses the switching surface transversally all along the branch.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.sharding import Mesh
from jaxtyping import Array

from .errors import CpgjaxError
from .limit_cycle import (
    Field,
    LimitCycle,
    _advance,
    _check_system,
    _eigvals,
    _finite_input,
    _flow,
    _is_network,
    _section_index,
    _states,
)
from .network import SwitchedNetwork, vector_field
from .sharding import map_batch
from .simulate import _cast, _lanes_last

__all__ = [
    "BIFURCATIONS",
    "Bifurcation",
    "Branch",
    "BranchStatus",
    "ContinuationError",
    "FoldCurve",
    "Hopf",
    "continue_cycle",
    "continue_fold",
    "find_hopf",
    "locate",
    "rotation_number",
    "select_parameter",
]

#: the kinds of bifurcation of cycles that :func:`locate` finds
BIFURCATIONS = ("fold", "period_doubling", "torus")


class ContinuationError(CpgjaxError):
    """A continuation could not start (the start is not a converged cycle of the system)."""


class BranchStatus(enum.IntEnum):
    """Status of each point of a :class:`Branch`. Interior points are ``OK``; the last point says
    why the branch ended; the slots after it are ``UNUSED``."""

    OK = 0
    BOUND = 1  # the branch reached a bound of the parameter range (this point is on it)
    BUDGET = 2  # max_points reached (or 4 max_points attempted steps)
    LOST = 3  # the corrector failed with steps down to min_step (or the period turned <= 0)
    EQUILIBRIUM = 4  # the cycle shrank below min_amplitude of its scale: a Hopf point ahead
    UNUSED = 5
    CLOSED = 6  # the branch came back to its start: a closed curve of cycles (an isola)


# ----------------------------------------------------------------------------- parameter selection

_PATH = re.compile(r"^([A-Za-z_][A-Za-z_0-9]*(?:\.[A-Za-z_][A-Za-z_0-9]*)*)(?:\[([0-9,\s]+)\])?$")


class _Path(eqx.Module):
    attrs: tuple[str, ...] = eqx.field(static=True)
    index: tuple[int, ...] = eqx.field(static=True)

    def where(self, system):
        node = system
        for a in self.attrs:
            node = node[a] if isinstance(node, dict) else getattr(node, a)
        return node

    def __str__(self):
        index = f"[{','.join(map(str, self.index))}]" if self.index else ""
        return ".".join(self.attrs) + index


def select_parameter(param: str | Callable | Sequence) -> tuple:
    """The parameter selectors of ``param``: a path string (``"params.mu"``,
    ``"negative.c_product[0,2]"``, several joined by commas), a function of the system returning
    a scalar leaf (as for :func:`equinox.tree_at`), or a sequence of these; all selected leaves
    take the same value."""
    if isinstance(param, str):
        items = re.split(r",(?![^\[]*\])", param)  # commas between paths, not inside an index
    else:
        items = [param] if callable(param) else list(param)
    out = []
    for item in items:
        if callable(item):
            out.append(item)
            continue
        if not isinstance(item, str):
            raise ValueError(f"continue_cycle: param must be a path string or a function, got {item!r}")
        m = _PATH.match(item.strip())
        if m is None:
            raise ValueError(f"continue_cycle: param path {item!r} is not of the form 'a.b[i,j]'")
        index = tuple(int(v) for v in m.group(2).split(",")) if m.group(2) else ()
        out.append(_Path(tuple(m.group(1).split(".")), index))
    if not out:
        raise ValueError(f"continue_cycle: no parameter selected by {param!r}")
    return tuple(out)


def _leaf(system, sel):
    where = sel.where if isinstance(sel, _Path) else sel
    return where(system)


def _get(system, selectors: tuple, batch: tuple[int, ...] = ()):
    """The parameter's value (of the first selector), shape ``batch``."""
    sel = selectors[0]
    leaf = jnp.asarray(_leaf(system, sel))
    if isinstance(sel, _Path) and sel.index:
        return leaf[(Ellipsis,) + sel.index]
    return leaf


def _set(system, selectors: tuple, value):
    for sel in selectors:
        if isinstance(sel, _Path):
            index = sel.index

            def replace(leaf, index=index):
                leaf = jnp.asarray(leaf)
                if index:
                    return leaf.at[index].set(value.astype(leaf.dtype) if eqx.is_array(value) else value)
                return jnp.broadcast_to(value, leaf.shape).astype(leaf.dtype)

            system = eqx.tree_at(sel.where, system, replace_fn=replace)
        else:
            system = eqx.tree_at(sel, system, value)
    return system


def _check_selectors(system, selectors: tuple, batch: tuple[int, ...]) -> None:
    for sel in selectors:
        try:
            leaf = _leaf(system, sel)
        except (AttributeError, KeyError, TypeError) as err:
            raise ValueError(f"continue_cycle: param {sel} selects nothing in {type(system).__name__}: {err}") from None
        shape = np.shape(leaf)
        if isinstance(sel, _Path) and sel.index:
            inner = shape[len(batch) :]
            if len(inner) != len(sel.index) or any(not 0 <= i < s for i, s in zip(sel.index, inner, strict=True)):
                raise ValueError(f"continue_cycle: param {sel} indexes a leaf of shape {inner} (batch {batch})")
        elif shape not in ((), batch):
            raise ValueError(
                f"continue_cycle: param {sel} selects a leaf of shape {shape}; a scalar (one per lane) is needed"
            )


# ----------------------------------------------------------------------------- the shooting problem


class _Setup(eqx.Module):
    """Per-branch constants of the scaled unknowns."""

    scale: Array  # (d,) the state components' scale
    period0: Array  # the period scale, seconds
    pscale: Array  # the parameter scale
    value: Array  # the section coordinate's value


class _Static(eqx.Module):
    selectors: tuple = eqx.field(static=True)
    steps: int = eqx.field(static=True)
    k: int = eqx.field(static=True)
    d: int = eqx.field(static=True)
    state_shape: tuple = eqx.field(static=True)


def _free(st: _Static) -> np.ndarray:
    return np.array([i for i in range(st.d) if i != st.k])


def _unpack(u, c: _Setup, st: _Static):
    free = _free(st)
    state = jnp.zeros(st.d, u.dtype).at[free].set(u[: st.d - 1] * c.scale[free]).at[st.k].set(c.value)
    return state, u[st.d - 1] * c.period0, u[st.d] * c.pscale


def _pack(state, period, p, c: _Setup, st: _Static):
    free = _free(st)
    return jnp.concatenate([state[free] / c.scale[free], jnp.stack([period / c.period0, p / c.pscale])])


def _flow_at(system, st: _Static, state, period, p):
    s = _set(system, st.selectors, p)
    return _flow(s, state, period, st.steps)


def _residual(u, system, c: _Setup, st: _Static):
    state, period, p = _unpack(u, c, st)
    return (_flow_at(system, st, state, period, p) - state) / c.scale


def _linearise(u, system, c: _Setup, st: _Static):
    """``(J, DP)``: the Jacobian ``(d, d + 1)`` of the scaled residual and the derivative of the
    Poincare map on the free components ``(d - 1, d - 1)``."""
    state, period, p = _unpack(u, c, st)
    M, fT, fp = jax.jacfwd(lambda y, T, q: _flow_at(system, st, y, T, q), argnums=(0, 1, 2))(state, period, p)
    free = _free(st)
    eye = jnp.eye(st.d, dtype=u.dtype)
    J = jnp.concatenate(
        [
            ((M - eye)[:, free] * c.scale[free][None]) / c.scale[:, None],
            (fT * c.period0 / c.scale)[:, None],
            (fp * c.pscale / c.scale)[:, None],
        ],
        axis=1,
    )
    P = M - jnp.outer(fT, M[st.k]) / fT[st.k]
    return J, P[free][:, free]


def _tangent(J, previous):
    """The unit null vector of ``J`` on the side of ``previous``: ``[J; previous] t = e_last``."""
    A = jnp.concatenate([J, previous[None]], axis=0)
    rhs = jnp.zeros(A.shape[0], J.dtype).at[-1].set(1.0)
    t = jnp.linalg.solve(A, rhs)
    return t / jnp.linalg.norm(t)


def _tests(mult: Array, tangent: Array) -> tuple[Array, Array, Array, Array]:
    """Test functions ``(fold, period doubling, torus, complex outside)`` of points with
    multipliers ``mult`` (``(..., d - 1)``) and tangents ``(..., d + 1)``."""
    fold = tangent[..., -1]
    pd = jnp.real(jnp.prod(mult + 1.0, axis=-1))
    m = mult.shape[-1]
    if m >= 2:
        i, j = np.triu_indices(m, 1)
        ns = jnp.real(jnp.prod(mult[..., i] * mult[..., j] - 1.0, axis=-1))
    else:
        ns = jnp.ones(mult.shape[:-1], jnp.real(mult).dtype)
    complex_out = jnp.sum((jnp.abs(jnp.imag(mult)) > 1e-7 * (1 + jnp.abs(mult))) & (jnp.abs(mult) > 1.0), axis=-1)
    return fold, pd, ns, complex_out


def _amplitude(system, state, period, p, st: _Static):
    s = _set(system, st.selectors, p)
    ys = _states(s, state, period / st.steps, st.steps - 1)  # (steps, d), one period
    return 0.5 * (_peak(ys) + _peak(-ys))


def _peak(ys):
    """The largest value of each periodic column of samples, refined by the parabola through the
    largest sample and its neighbours (exact to O(N^-4) for a smooth cycle, where the largest
    sample alone is off by O(N^-2))."""
    n = ys.shape[0]
    j = jnp.argmax(ys, 0)
    cols = jnp.arange(ys.shape[1])
    a, b, c = ys[(j - 1) % n, cols], ys[j, cols], ys[(j + 1) % n, cols]
    curvature = a - 2 * b + c
    return b - jnp.where(curvature < 0, (a - c) ** 2 / (8 * jnp.where(curvature < 0, curvature, -1.0)), 0.0)


def _correct(system, u_pred, tangent, c: _Setup, st: _Static, tol: float, max_newton: int):
    def equations(u, _):
        return jnp.concatenate([_residual(u, system, c, st), jnp.dot(tangent, u - u_pred)[None]])

    sol = optx.root_find(equations, optx.Newton(rtol=tol, atol=tol), u_pred, max_steps=max_newton, throw=False)
    u = sol.value
    r = jnp.max(jnp.abs(_residual(u, system, c, st)))
    ok = (sol.result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(u)) & (r < 1e3 * tol)
    return u, ok, sol.stats["num_steps"]


# ----------------------------------------------------------------------------- the branch


class Branch(eqx.Module):
    """A branch of periodic orbits (or a batch of them, with a leading lane axis) from
    :func:`continue_cycle`. Arrays hold ``max_points`` slots; the ``count`` first are the branch,
    the rest are ``UNUSED`` (NaN).

    ``param``: the parameter; ``period`` (seconds); ``state`` (``(N,) + state_shape``): the point on
    the section; ``amplitude`` (``(N,) + state_shape``): each component's half-range on the orbit;
    ``multipliers`` (``(N, d - 1)``, complex): the nontrivial Floquet multipliers; ``stable``: all of
    them inside the unit circle; ``status``: a :class:`BranchStatus` per point; ``tangent`` and
    ``step``: the unit tangent of the scaled unknowns at each point and the step taken from it to
    the next (what :func:`locate` corrects from); ``setup``: the scales of the unknowns.
    """

    param: Array
    period: Array
    state: Array
    amplitude: Array
    multipliers: Array
    stable: Array
    status: Array
    count: Array
    u: Array
    tangent: Array
    step: Array
    setup: _Setup
    static: _Static = eqx.field(static=True)

    @property
    def end(self) -> Array:
        """The :class:`BranchStatus` of the last point: why the branch ended."""
        last = jnp.maximum(self.count - 1, 0)
        return jnp.take_along_axis(self.status, last[..., None], axis=-1)[..., 0]

    @property
    def leading_multiplier(self) -> Array:
        """Largest modulus of the nontrivial multipliers, per point."""
        return jnp.max(jnp.abs(self.multipliers), axis=-1)

    def tests(self) -> tuple[Array, Array, Array, Array]:
        """Test functions per point: ``(fold, period doubling, torus, complex multipliers outside
        the unit circle)`` (see the module's docstring)."""
        return _tests(self.multipliers, self.tangent)


def _run_branch(system, u0, t0, c: _Setup, st: _Static, cfg: dict, hopf_start):
    """One branch from ``u0`` with initial tangent ``t0`` (a while loop over steps)."""
    N = cfg["max_points"]
    d = st.d
    dtype = u0.dtype
    cplx = jnp.result_type(dtype, jnp.complex64)
    lo, hi = cfg["lo"], cfg["hi"]

    def evaluate(u, t_prev):
        J, DP = _linearise(u, system, c, st)
        t = _tangent(J, t_prev)
        state, period, p = _unpack(u, c, st)
        amp = _amplitude(system, state, period, p, st)
        # the sense in which the orbit crosses the section (the sign of the section coordinate's
        # rate there): it flips where the branch runs through an equilibrium (a Hopf point) and
        # comes back as the same cycles seen at their other crossing
        sense = jnp.sign(J[st.k, st.d - 1]).astype(jnp.int32)
        return t, _eigvals(DP).astype(cplx), amp, sense

    if hopf_start:
        t_first = t0
        state, period, p = _unpack(u0, c, st)
        amp0 = jnp.zeros(d, dtype)
        mult0 = jnp.full(d - 1, jnp.nan, cplx)
        sense0 = jnp.int32(0)
    else:
        t_first, mult0, amp0, sense0 = evaluate(u0, t0)
        t_first = jnp.where(jnp.dot(t_first, t0) < 0, -t_first, t_first)
    buf = {
        "u": jnp.full((N, d + 1), jnp.nan, dtype).at[0].set(u0),
        "t": jnp.full((N, d + 1), jnp.nan, dtype).at[0].set(t_first),
        "h": jnp.full((N,), jnp.nan, dtype),
        "amp": jnp.full((N, d), jnp.nan, dtype).at[0].set(amp0),
        "mult": jnp.full((N, d - 1), jnp.nan, cplx).at[0].set(mult0),
        "status": jnp.full((N,), BranchStatus.UNUSED, jnp.int32).at[0].set(BranchStatus.OK),
    }
    carry0 = dict(
        i=jnp.int32(0),
        attempts=jnp.int32(0),
        h=jnp.asarray(cfg["step"], dtype),
        done=jnp.asarray(N == 1),
        end=jnp.int32(BranchStatus.BUDGET),
        sense=sense0,
        buf=buf,
    )

    def cond(cr):
        return ~cr["done"]

    def body(cr):
        i, h, b = cr["i"], cr["h"], cr["buf"]
        u, t = b["u"][i], b["t"][i]
        u_pred = u + h * t
        u_new, ok, newton_steps = _correct(system, u_pred, t, c, st, cfg["tol"], cfg["max_newton"])
        t_new, mult, amp, sense = evaluate(u_new, t)
        _, period, p = _unpack(u_new, c, st)
        turn = jnp.dot(t_new, t)
        ok = ok & (period > 0) & jnp.all(jnp.isfinite(t_new)) & jnp.all(jnp.isfinite(amp))
        ok = ok & (turn > cfg["max_turn"]) & (jnp.linalg.norm(u_new - u_pred) < cfg["max_jump"] * h)
        out_of_range = (p < lo) | (p > hi)
        through = ok & (cr["sense"] != 0) & (sense != cr["sense"])
        # back at the start after going round a closed curve
        closed = ok & (i >= 3) & (jnp.linalg.norm(u_new - b["u"][0]) < 1.5 * h) & (jnp.dot(t_new, b["t"][0]) > 0)
        accept = ok & ~out_of_range & ~through
        small = jnp.max(amp / c.scale)
        shrinking = small < cfg["min_amplitude"]
        shrinking = (shrinking & (small < jnp.max(b["amp"][i] / c.scale))) | through
        accept_shrinking = (accept | through) & shrinking
        j = i + 1
        stored = {
            "u": b["u"].at[j].set(u_new),
            "t": b["t"].at[j].set(t_new),
            "h": b["h"].at[i].set(h),
            "amp": b["amp"].at[j].set(amp),
            "mult": b["mult"].at[j].set(mult),
            "status": b["status"].at[j].set(BranchStatus.OK),
        }
        b = jax.tree.map(lambda new, old: jnp.where(accept, new, old), stored, b)
        i_next = jnp.where(accept, j, i)
        grow = jnp.where(newton_steps <= 3, cfg["grow"], 1.0)
        h_next = jnp.where(accept, jnp.minimum(h * grow, cfg["max_step"]), 0.5 * h)
        attempts = cr["attempts"] + 1
        end = jnp.where(
            accept & closed,
            BranchStatus.CLOSED,
            jnp.where(
                ok & out_of_range,
                BranchStatus.BOUND,
                jnp.where(
                    accept_shrinking,
                    BranchStatus.EQUILIBRIUM,
                    jnp.where(~ok & (h_next < cfg["min_step"]), BranchStatus.LOST, BranchStatus.BUDGET),
                ),
            ),
        ).astype(jnp.int32)
        done = (
            (ok & out_of_range)
            | accept_shrinking
            | (accept & closed)
            | (~ok & (h_next < cfg["min_step"]))
            | (i_next >= N - 1)
            | (attempts >= 4 * N)
        )
        sense = jnp.where(accept, sense, cr["sense"])
        beyond = jnp.where(ok & out_of_range, u_new, cr["beyond"])
        return dict(i=i_next, attempts=attempts, h=h_next, done=done, end=end, sense=sense, beyond=beyond, buf=b)

    carry0["beyond"] = jnp.full(d + 1, jnp.nan, dtype)
    cr = jax.lax.while_loop(cond, body, carry0)
    b = cr["buf"]
    i = cr["i"]
    status = b["status"].at[i].set(jnp.where(N == 1, BranchStatus.BUDGET, cr["end"]))
    # land on the bound: the point between the last one and the one beyond it with the parameter
    # at the bound, corrected on that hyperplane
    u_last, u_out = b["u"][i], cr["beyond"]
    bound = jnp.where(u_out[d] * c.pscale > hi, hi, lo) / c.pscale
    frac = (bound - u_last[d]) / jnp.where(u_out[d] == u_last[d], 1.0, u_out[d] - u_last[d])
    u_guess = jnp.where(jnp.isfinite(u_out), u_last + frac * (u_out - u_last), u_last)
    e_p = jnp.zeros(d + 1, dtype).at[d].set(1.0)
    u_end, ok_end, _ = _correct(system, u_guess.at[d].set(bound), e_p, c, st, cfg["tol"], cfg["max_newton"])
    t_end, mult_end, amp_end, _ = evaluate(u_end, b["t"][i])
    land = (cr["end"] == BranchStatus.BOUND) & ok_end & (i + 1 < N) & jnp.all(jnp.isfinite(t_end))
    landed = {
        "u": b["u"].at[i + 1].set(u_end),
        "t": b["t"].at[i + 1].set(t_end),
        "h": b["h"].at[i].set(jnp.dot(u_end - u_last, b["t"][i])),
        "amp": b["amp"].at[i + 1].set(amp_end),
        "mult": b["mult"].at[i + 1].set(mult_end),
        "status": status.at[i].set(BranchStatus.OK).at[i + 1].set(BranchStatus.BOUND),
    }
    b = jax.tree.map(lambda new, old: jnp.where(land, new, old), landed, dict(b, status=status))
    status = b["status"]
    i = jnp.where(land, i + 1, i)
    cr = dict(cr, i=i)
    states, periods, params = jax.vmap(lambda u: _unpack(u, c, st))(b["u"])
    used = status != BranchStatus.UNUSED
    nan = jnp.where(used, 0.0, jnp.nan).astype(dtype)
    mult = b["mult"]
    stable = jnp.all(jnp.abs(mult) < 1.0, axis=-1) & used
    return Branch(
        param=params + nan,
        period=periods + nan,
        state=(states + nan[:, None]).reshape((N,) + st.state_shape),
        amplitude=b["amp"].reshape((N,) + st.state_shape),
        multipliers=mult,
        stable=stable,
        status=status,
        count=cr["i"] + 1,
        u=b["u"],
        tangent=b["t"],
        step=b["h"],
        setup=c,
        static=st,
    )


class Hopf(eqx.Module):
    """A Hopf point of an equilibrium (:func:`find_hopf`): the parameter, the equilibrium
    (``state_shape``), the frequency ``omega`` (rad/s) of the crossing pair ``+- i omega`` and its
    eigenvector (complex, flattened), and the real part of the pair on either side of ``param``."""

    param: Array
    equilibrium: Array
    omega: Array
    eigenvector: Array


def _field_fn(system) -> Callable:
    if isinstance(system, Field):
        return lambda y: system.field(0.0, y, system.params)
    if isinstance(system, SwitchedNetwork):
        raise ValueError("find_hopf: a switched network has no smooth equilibria; pass one of its HybridNetworks")
    return lambda y: vector_field(0.0, y.reshape(2, system.n), system).reshape(-1)


def _check_stepping(fn: str, max_points, step, min_step, max_step, grow, max_turn) -> None:
    """The step controls shared by :func:`continue_cycle` and :func:`continue_fold`."""
    if int(max_points) != max_points or max_points < 1:
        raise ValueError(f"{fn}: max_points must be a positive integer, got {max_points}")
    if not 0 < min_step <= step <= max_step:
        raise ValueError(f"{fn}: need 0 < min_step <= step <= max_step, got {min_step}, {step}, {max_step}")
    if not 1.0 <= grow <= 4.0:
        raise ValueError(f"{fn}: grow must be in [1, 4], got {grow}")
    if not -1.0 < max_turn < 1.0:
        raise ValueError(f"{fn}: max_turn must be a cosine in (-1, 1), got {max_turn}")


def continue_cycle(
    system,
    cycle: LimitCycle | Hopf,
    param: str | Callable | Sequence,
    *,
    bounds: tuple[float, float] = (-math.inf, math.inf),
    direction: int = 1,
    max_points: int = 200,
    step: float = 0.02,
    min_step: float = 1e-6,
    max_step: float = 0.5,
    grow: float = 1.5,
    max_turn: float = 0.9,
    param_scale: float | None = None,
    min_amplitude: float = 1e-3,
    reference: int | None = None,
    steps_per_period: int | None = None,
    tol: float | None = None,
    max_newton: int = 8,
    mesh: Mesh | None = None,
) -> Branch:
    """Continue a branch of periodic orbits of ``system`` from ``cycle`` as ``param`` moves.

    Args:
        system: a network or a :class:`~cpgjax.limit_cycle.Field`; with a leading batch axis, one
            branch per lane (vmapped).
        cycle: the start, found by :func:`~cpgjax.limit_cycle.find_limit_cycle` at the system's
            parameter value (one per lane for a batch), or a :class:`Hopf` point of
            :func:`find_hopf` (the branch then grows out of the equilibrium).
        param: the parameter (see :func:`select_parameter`): a path like ``"params.mu"`` or
            ``"Omega[0],Omega[2]"``, or a function of the system as for :func:`equinox.tree_at`.
        bounds: the parameter range; a branch that leaves it ends with a point on the bound.
        direction: +1 to start towards larger parameter values, -1 towards smaller, or one of
            them per lane (from a Hopf point: the branch leaves the equilibrium on whichever side
            the cycles exist).
        max_points: the step budget: points kept (the start included; at most ``4 max_points``
            attempted steps).
        step, min_step, max_step: initial, smallest and largest arclength steps in the scaled
            unknowns (state / its half-range, period / the start's period, parameter /
            ``param_scale``).
        grow: the step's growth after a correction of at most 3 Newton steps; it halves after a
            failed one.
        max_turn: smallest cosine between consecutive tangents of an accepted step.
        param_scale: the parameter's unit in the arclength (default ``max(|p0|, 0.1)``).
        min_amplitude: the branch ends (``EQUILIBRIUM``) where the largest half-range falls below
            this fraction of the start's scale while shrinking.
        reference: the section coordinate (default: as :func:`~cpgjax.limit_cycle.find_limit_cycle`;
            from a Hopf point, the component that moves most in the eigenvector).
        steps_per_period: RK4 steps per period (default: the cycle's; 128 from a Hopf point).
        tol: Newton tolerance (default 1e-10 in float64, 1e-5 in float32).
        max_newton: Newton iterations per correction.
        mesh: split a batch of branches over this mesh's devices.

    Returns:
        a :class:`Branch`.
    """
    _check_system(system, "continue_cycle")
    directions = np.asarray(direction)
    if directions.size == 0 or not np.all(np.isin(directions, (1, -1))):
        raise ValueError(f"continue_cycle: direction must be +1 or -1 (or one of them per lane), got {direction}")
    _check_stepping("continue_cycle", max_points, step, min_step, max_step, grow, max_turn)
    lo, hi = (float(b) for b in bounds)
    if not lo < hi:
        raise ValueError(f"continue_cycle: bounds must be (low, high) with low < high, got {bounds}")
    selectors = select_parameter(param)
    batch = system.batch_shape
    if len(batch) > 1:
        raise ValueError(f"continue_cycle: systems take one batch axis, got batch shape {batch}")
    _check_selectors(system, selectors, batch)
    hopf_start = isinstance(cycle, Hopf)
    if hopf_start:
        dtype = jnp.asarray(cycle.equilibrium).dtype
        state_shape = cycle.equilibrium.shape[len(batch) :]
    else:
        if not isinstance(cycle, LimitCycle):
            raise ValueError(f"continue_cycle: cycle must be a LimitCycle or a Hopf point, got {type(cycle).__name__}")
        dtype = cycle.state.dtype
        state_shape = cycle.state.shape[cycle.period.ndim :]
        if cycle.period.shape != batch:
            raise ValueError(f"continue_cycle: cycle batch {cycle.period.shape} differs from system batch {batch}")
        status = np.asarray(cycle.status)
        if not np.all(status == 0):
            raise ContinuationError(f"continue_cycle: the start cycle was not found (status {status})")
    d = int(np.prod(state_shape))
    if hopf_start:
        if reference is None:
            moves = np.abs(np.asarray(cycle.eigenvector)).reshape(-1, d)
            reference = int(np.argmax(moves.max(0)))
        k = int(reference)
        steps = 128 if steps_per_period is None else int(steps_per_period)
    else:
        k = _section_index(system, reference) if reference is not None or _is_network(system) else 0
        steps = cycle.orbit.shape[cycle.period.ndim] if steps_per_period is None else int(steps_per_period)
    if not 0 <= k < d:
        raise ValueError(f"continue_cycle: reference={reference} is not a component of a state of size {d}")
    if steps < 8:
        raise ValueError(f"continue_cycle: steps_per_period must be >= 8, got {steps}")
    tol = (1e-10 if dtype == jnp.float64 else 1e-5) if tol is None else float(tol)
    system = _cast(system, dtype)
    p0 = jnp.asarray(cycle.param if hopf_start else _get(system, selectors), dtype)
    if p0.shape != batch:
        raise ValueError(f"continue_cycle: param selects shape {p0.shape}, expected the batch shape {batch}")
    if param_scale is None:
        pscale = jnp.maximum(jnp.abs(p0), 0.1)
    else:
        if not param_scale > 0:
            raise ValueError(f"continue_cycle: param_scale must be > 0, got {param_scale}")
        pscale = jnp.full(batch, param_scale, dtype)
    if not np.all((np.asarray(p0) >= lo) & (np.asarray(p0) <= hi)):
        raise ValueError(f"continue_cycle: the start's parameter {np.asarray(p0)} is outside bounds {bounds}")
    flat = (lambda x: x.reshape(batch + (d,))) if batch else (lambda x: x.reshape(d))
    if hopf_start:
        value = flat(cycle.equilibrium)[..., k]
        scale = jnp.ones(batch + (d,), dtype)
        period0 = 2 * jnp.pi / cycle.omega
        state0 = flat(cycle.equilibrium)
        v = jnp.asarray(cycle.eigenvector).reshape(batch + (d,))
        vk = v[..., k]
        # the point of the eigen-plane on the section x_k = value: Re(v e^{i phi}) with v_k e^{i phi} imaginary
        rot = jnp.exp(1j * (jnp.pi / 2 - jnp.angle(vk)))
        direction_state = jnp.real(v * rot[..., None]).astype(dtype)
        direction_state = direction_state / jnp.linalg.norm(direction_state, axis=-1, keepdims=True)
    else:
        value = flat(cycle.state)[..., k]
        scale = flat(cycle.scale)
        period0 = cycle.period
        state0 = flat(cycle.state)
    setup = _Setup(scale=scale, period0=jnp.asarray(period0, dtype), pscale=pscale, value=value)
    st = _Static(selectors=selectors, steps=steps, k=k, d=d, state_shape=state_shape)
    static_cfg = (("max_points", int(max_points)), ("max_newton", int(max_newton)), ("tol", tol))
    # the numbers as arrays: other bounds or steps reuse the compiled continuation
    dyn = {
        key: jnp.asarray(value, dtype)
        for key, value in dict(
            step=step,
            min_step=min_step,
            max_step=max_step,
            grow=grow,
            max_turn=max_turn,
            max_jump=2.0,
            min_amplitude=min_amplitude,
            lo=lo if math.isfinite(lo) else -jnp.finfo(dtype).max,
            hi=hi if math.isfinite(hi) else jnp.finfo(dtype).max,
        ).items()
    }
    if hopf_start:
        free = _free(st)
        t0 = jnp.concatenate(
            [direction_state[..., free], jnp.zeros(batch + (2,), dtype)], axis=-1
        )  # scale is one: the state's units
    else:
        if directions.ndim and directions.shape != batch:
            raise ValueError(f"continue_cycle: {directions.size} directions for a batch of shape {batch}")
        t0 = jnp.zeros(batch + (d + 1,), dtype).at[..., d].set(jnp.asarray(directions, dtype))
    return _continue(system, state0, setup, t0, st, static_cfg, dyn, hopf_start, mesh, p0)


@eqx.filter_jit
def _continue(system, state0, setup, t0, st, static_cfg, dyn, hopf_start, mesh, p0):
    cfg = {**dict(static_cfg), **dyn}

    def one(system, state0, setup, t0, p0):
        period0 = setup.period0
        u0 = _pack(state0, period0, p0, setup, st)
        return _run_branch(system, u0, t0, setup, st, cfg, hopf_start)

    if not system.batch_shape:
        if mesh is not None:
            raise ValueError("continue_cycle: a mesh splits a batch; got one system")
        return one(system, state0, setup, t0, p0)
    system_axes = jax.tree.map(lambda x: 0 if eqx.is_array(x) and x.ndim else None, system)

    def lanes(system, state0, setup, t0, p0):
        return eqx.filter_vmap(one, in_axes=(system_axes, 0, 0, 0, 0))(system, state0, setup, t0, p0)

    return map_batch(lanes, mesh, system, state0, setup, t0, p0)


# ----------------------------------------------------------------------------- locating bifurcations


@dataclasses.dataclass(frozen=True)
class Bifurcation:
    """A bifurcation of cycles located on a branch by :func:`locate`: its ``kind`` (one of
    :data:`BIFURCATIONS`), the branch ``lane`` (0 for a single branch) and the ``index`` of the
    point before it, the parameter, period, state on the section, amplitude and multipliers
    there, and the test function's value at the located point (near zero)."""

    kind: str
    lane: int
    index: int
    param: float
    period: float
    state: np.ndarray
    amplitude: np.ndarray
    multipliers: np.ndarray
    test: float

    def as_dict(self) -> dict:
        m = np.asarray(self.multipliers)
        return {
            "kind": self.kind,
            "lane": self.lane,
            "index": self.index,
            "param": float(self.param),
            "period": float(self.period),
            "amplitude": np.asarray(self.amplitude).reshape(-1).tolist(),
            "multipliers_real": m.real.tolist(),
            "multipliers_imag": m.imag.tolist(),
            "test": float(self.test),
        }


def _brackets(branch: Branch, kinds: tuple[str, ...]) -> list[tuple[str, int, int]]:
    """``(kind, lane, index)`` of consecutive points whose test function changes sign."""
    fold, pd, ns, cout = (np.asarray(x) for x in branch.tests())
    status = np.asarray(branch.status)
    count = np.asarray(branch.count)
    lanes = status.shape[0] if status.ndim == 2 else None
    out = []
    for lane in range(lanes or 1):
        sl = (lane,) if lanes else ()
        n = int(count[sl])
        f, q, t, c = fold[sl][:n], pd[sl][:n], ns[sl][:n], cout[sl][:n]
        ok = np.isfinite(f) & np.isfinite(q) & np.isfinite(t)
        for i in range(n - 1):
            if not (ok[i] and ok[i + 1]):
                continue
            if "fold" in kinds and f[i] * f[i + 1] < 0:
                out.append(("fold", lane, i))
            if "period_doubling" in kinds and q[i] * q[i + 1] < 0:
                out.append(("period_doubling", lane, i))
            if "torus" in kinds and t[i] * t[i + 1] < 0 and c[i] != c[i + 1]:
                out.append(("torus", lane, i))
    return out


def _bisect_one(system, u, t, h, which, c: _Setup, st: _Static, tol: float, max_newton: int, iters: int):
    """Bisection in the arclength ``sigma in [0, h]`` from ``u`` along ``t`` of the test function
    ``which`` (0 fold, 1 period doubling, 2 torus)."""

    def point(sigma):
        un, ok, _ = _correct(system, u + sigma * t, t, c, st, tol, max_newton)
        J, DP = _linearise(un, system, c, st)
        tn = _tangent(J, t)
        mult = _eigvals(DP)
        fold, pd, ns, _ = _tests(mult, tn)
        value = jnp.stack([fold, pd, ns])[which]
        return un, value, ok, mult

    _, g0, _, _ = point(jnp.zeros((), u.dtype))

    def body(_, lohi):
        a, b = lohi
        m = 0.5 * (a + b)
        _, gm, _, _ = point(m)
        same = jnp.sign(gm) == jnp.sign(g0)
        return jnp.where(same, m, a), jnp.where(same, b, m)

    a, b = jax.lax.fori_loop(0, iters, body, (jnp.zeros((), u.dtype), jnp.asarray(h, u.dtype)))
    un, value, ok, mult = point(0.5 * (a + b))
    state, period, p = _unpack(un, c, st)
    amp = _amplitude(system, state, period, p, st)
    return state, period, p, amp, mult, value, ok


@eqx.filter_jit
def _bisect(system, u, t, h, which, setup, st, tol, max_newton, iters, batched):
    fn = lambda s, u_, t_, h_, w_, c_: _bisect_one(s, u_, t_, h_, w_, c_, st, tol, max_newton, iters)  # noqa: E731
    if not batched:
        return jax.vmap(lambda *a: fn(system, *a))(u, t, h, which, setup)
    system_axes = jax.tree.map(lambda x: 0 if eqx.is_array(x) and x.ndim else None, system)
    return eqx.filter_vmap(fn, in_axes=(system_axes, 0, 0, 0, 0, 0))(system, u, t, h, which, setup)


def locate(
    system,
    branch: Branch,
    *,
    kinds: Sequence[str] = BIFURCATIONS,
    iterations: int = 40,
    tol: float | None = None,
    max_newton: int = 12,
) -> list[Bifurcation]:
    """Find and locate the bifurcations of cycles along ``branch`` (one branch of
    :func:`continue_cycle`, or a batch of them with the same batched ``system``).

    A change of sign of a test function between consecutive points (the module's docstring
    lists them) brackets a bifurcation; ``iterations`` bisection steps in the arclength from the
    earlier point, each correcting a point on the branch, locate it to ``2^-iterations`` of the
    step. All brackets of all lanes are bisected at once (vmapped). Returns the bifurcations in
    order of lane and position along the branch; a located point whose correction failed is
    left out.
    """
    kinds = tuple(kinds)
    bad = [k for k in kinds if k not in BIFURCATIONS]
    if bad:
        raise ValueError(f"locate: unknown kinds {bad}; expected some of {BIFURCATIONS}")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"locate: iterations must be a positive integer, got {iterations}")
    batch = branch.status.shape[:-1]
    if system.batch_shape != batch:
        raise ValueError(f"locate: system batch {system.batch_shape} differs from the branch's {batch}")
    found = _brackets(branch, kinds)
    if not found:
        return []
    dtype = branch.u.dtype
    tol = (1e-10 if dtype == jnp.float64 else 1e-5) if tol is None else float(tol)
    system = _cast(system, dtype)
    lanes = np.array([lane for _, lane, _ in found])
    index = np.array([i for _, _, i in found])
    which = jnp.asarray([BIFURCATIONS.index(kind) for kind, _, _ in found])

    def pick(x):
        return x[lanes, index] if batch else x[index]

    u, t, h = pick(branch.u), pick(branch.tangent), pick(branch.step)
    setup = jax.tree.map(lambda x: x[lanes] if batch else jnp.broadcast_to(x, (len(found),) + x.shape), branch.setup)
    lane_system = jax.tree.map(lambda x: x[lanes] if eqx.is_array(x) and x.ndim else x, system) if batch else system
    state, period, p, amp, mult, value, ok = _bisect(
        lane_system, u, t, h, which, setup, branch.static, tol, int(max_newton), int(iterations), bool(batch)
    )
    out = []
    shape = branch.static.state_shape
    for n, (kind, lane, i) in enumerate(found):
        if not bool(ok[n]):
            continue
        out.append(
            Bifurcation(
                kind=kind,
                lane=int(lane),
                index=int(i),
                param=float(p[n]),
                period=float(period[n]),
                state=np.asarray(state[n]).reshape(shape),
                amplitude=np.asarray(amp[n]).reshape(shape),
                multipliers=np.asarray(mult[n]),
                test=float(value[n]),
            )
        )
    return out


# ----------------------------------------------------------------------------- two-parameter fold curves


class _FoldStatic(eqx.Module):
    st: _Static
    second: tuple = eqx.field(static=True)


def _fold_split(w, system, fs: _FoldStatic, qscale):
    """The branch's unknowns ``u`` and the system at the second parameter ``w[-1] * qscale``."""
    return w[:-1], _set(system, fs.second, w[-1] * qscale)


def _fold_equations(w, system, c: _Setup, fs: _FoldStatic, qscale, border):
    """The cycle's ``d`` shooting equations and the fold's test function ``g``: with ``A`` the
    Jacobian of the shooting equations in the state and the period (the square part of
    :func:`_linearise`'s ``J``), ``[[A, b], [e^T, 0]] [v; g] = [0; 1]``. ``g`` vanishes exactly where
    ``A`` is singular, a multiplier at +1 beside the trivial one (Govaerts 2000's minimally
    augmented system; the bordering vectors ``b``, ``e`` are ``A``'s left and right singular
    vectors of its smallest singular value at the previous point)."""
    u, s = _fold_split(w, system, fs, qscale)
    st = fs.st
    J, _ = _linearise(u, s, c, st)
    b, e = border
    bordered = jnp.block([[J[:, : st.d], b[:, None]], [e[None], jnp.zeros((1, 1), w.dtype)]])
    g = jnp.linalg.solve(bordered, jnp.zeros(st.d + 1, w.dtype).at[-1].set(1.0))[-1]
    return jnp.concatenate([_residual(u, s, c, st), g[None]])


@eqx.filter_jit
def _fold_correct(system, w_pred, tangent, c, fs, qscale, border, tol, max_newton):
    def equations(w, _):
        return jnp.concatenate([_fold_equations(w, system, c, fs, qscale, border), jnp.dot(tangent, w - w_pred)[None]])

    sol = optx.root_find(equations, optx.Newton(rtol=tol, atol=tol), w_pred, max_steps=max_newton, throw=False)
    w = sol.value
    r = jnp.max(jnp.abs(_fold_equations(w, system, c, fs, qscale, border)))
    ok = (sol.result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(w)) & (r < 1e3 * tol)
    return w, ok, sol.stats["num_steps"]


def _border(J, d: int):
    """The bordering vectors of :func:`_fold_equations`: the left and right singular vectors of the
    smallest singular value of ``J``'s square part; NaN where ``J`` is not finite
    (:func:`cpgjax.limit_cycle._finite_input`)."""
    finite, square = _finite_input(J[:, :d])
    U, _, Vt = jnp.linalg.svd(square)
    return jnp.where(finite, U[:, -1], jnp.nan), jnp.where(finite, Vt[-1], jnp.nan)


@eqx.filter_jit
def _fold_border(system, w, c, fs, qscale):
    u, s = _fold_split(w, system, fs, qscale)
    return _border(_linearise(u, s, c, fs.st)[0], fs.st.d)


@eqx.filter_jit
def _fold_point(system, w, t_prev, c, fs, qscale, border):
    """At a point of the curve: its unit tangent (on the side of ``t_prev``), the new bordering
    vectors, the multipliers, the state and the period."""
    tangent = _tangent(jax.jacfwd(lambda v: _fold_equations(v, system, c, fs, qscale, border))(w), t_prev)
    u, s = _fold_split(w, system, fs, qscale)
    J, DP = _linearise(u, s, c, fs.st)
    state, period, p = _unpack(u, c, fs.st)
    return tangent, _border(J, fs.st.d), _eigvals(DP), state, period, p


def _fold_row(p, q, period, state, mult) -> tuple:
    """One point of a :class:`FoldCurve`, on the host."""
    return (float(p), float(q), float(period), np.asarray(state), np.asarray(mult), BranchStatus.OK)


def _fold_land(system, w, w_out, t, limits, c, fs, qscale, border, tol, max_newton):
    """The fold on the bound that the step from ``w`` to ``w_out`` crossed: interpolated, then
    corrected with that parameter held at the bound; ``None`` if the correction fails."""
    lo, hi, flo, fhi = limits
    d = fs.st.d
    scales = {-1: float(qscale), d: float(c.pscale)}
    for index, (low, high) in ((-1, (lo, hi)), (d, (flo, fhi))):
        a, b = float(w[index]) * scales[index], float(w_out[index]) * scales[index]
        if low <= b <= high or a == b:
            continue
        bound = high if b > high else low
        guess = w + (bound - a) / (b - a) * (w_out - w)
        held = jnp.zeros_like(w).at[index].set(1.0)
        landed, ok, _ = _fold_correct(
            system, guess.at[index].set(bound / scales[index]), held, c, fs, qscale, border, tol, max_newton
        )
        if not bool(ok):
            return None
        _, _, mult, state, period, p = _fold_point(system, landed, t, c, fs, qscale, border)
        return _fold_row(p, landed[-1] * qscale, period, state, mult)
    return None


@dataclasses.dataclass(frozen=True)
class FoldCurve:
    """A curve of folds of cycles in two parameters (:func:`continue_fold`), ``count`` points:
    the ``first`` parameter (the branch's) and the ``second``; the ``period`` (s), the ``state`` on
    the section and the nontrivial ``multipliers`` at each fold (one of them is +1 there), and a
    :class:`BranchStatus` per point, the last saying why the curve ended (``BOUND``, ``BUDGET`` or
    ``LOST``)."""

    first: np.ndarray
    second: np.ndarray
    period: np.ndarray
    state: np.ndarray
    multipliers: np.ndarray
    status: np.ndarray

    @property
    def count(self) -> int:
        return int(self.first.shape[0])

    @property
    def end(self) -> BranchStatus:
        return BranchStatus(int(self.status[-1]))


def continue_fold(
    system,
    branch: Branch,
    fold: Bifurcation,
    second: str | Callable | Sequence,
    *,
    bounds: tuple[float, float] = (-math.inf, math.inf),
    first_bounds: tuple[float, float] = (-math.inf, math.inf),
    direction: int = 1,
    max_points: int = 100,
    step: float = 0.02,
    min_step: float = 1e-5,
    max_step: float = 0.2,
    grow: float = 1.5,
    max_turn: float = 0.9,
    second_scale: float | None = None,
    tol: float | None = None,
    max_newton: int = 10,
) -> FoldCurve:
    """Follow a fold of cycles located on ``branch`` (by :func:`locate`) as a second parameter
    moves: two-parameter continuation of the fold curve.

    The unknowns are the branch's (the state on the section, the period, the first parameter) and
    the ``second`` parameter (a path or function as for :func:`select_parameter`, scaled by
    ``second_scale``, default ``max(|value|, 0.1)``); the equations are the shooting equations and
    the fold's test function (see ``_fold_equations``: the minimally augmented system, whose test
    function is regular at the fold, where the branch's tangent test is not). Pseudo-arclength
    steps as in :func:`continue_cycle` (``step``, ``min_step``, ``max_step``, ``grow``,
    ``max_turn``); ``direction`` +1 starts towards larger values of the second parameter. The
    curve ends on the bound of either parameter (``bounds`` for the second, ``first_bounds`` for
    the first; the last point is corrected onto it), after ``max_points`` points, or when the step
    falls below ``min_step``. A Python loop over points, each a compiled correction: for a few
    curves, not a batch.
    """
    if fold.kind != "fold":
        raise ValueError(f"continue_fold: needs a fold of cycles, got a {fold.kind!r} bifurcation")
    if direction not in (1, -1):
        raise ValueError(f"continue_fold: direction must be +1 or -1, got {direction}")
    _check_stepping("continue_fold", max_points, step, min_step, max_step, grow, max_turn)
    lo, hi = (float(v) for v in bounds)
    flo, fhi = (float(v) for v in first_bounds)
    if not (lo < hi and flo < fhi):
        raise ValueError(f"continue_fold: bounds must be (low, high) with low < high, got {bounds}, {first_bounds}")
    batch = branch.status.shape[:-1]
    if system.batch_shape != batch:
        raise ValueError(f"continue_fold: system batch {system.batch_shape} differs from the branch's {batch}")
    st = branch.static
    dtype = branch.u.dtype
    tol = (1e-10 if dtype == jnp.float64 else 1e-5) if tol is None else float(tol)
    system = _cast(system, dtype)
    if batch:
        system = jax.tree.map(lambda x: x[fold.lane] if eqx.is_array(x) and x.ndim else x, system)
        c = jax.tree.map(lambda x: x[fold.lane], branch.setup)
    else:
        c = branch.setup
    selectors = select_parameter(second)
    _check_selectors(system, selectors, ())
    fs = _FoldStatic(st=st, second=selectors)
    q0 = float(_get(system, selectors))
    if not lo <= q0 <= hi:
        raise ValueError(f"continue_fold: the second parameter's value {q0} is outside bounds {bounds}")
    qscale = jnp.asarray(max(abs(q0), 0.1) if second_scale is None else float(second_scale), dtype)
    if not qscale > 0:
        raise ValueError(f"continue_fold: second_scale must be > 0, got {second_scale}")
    u0 = _pack(
        jnp.asarray(fold.state, dtype).reshape(st.d),
        jnp.asarray(fold.period, dtype),
        jnp.asarray(fold.param, dtype),
        c,
        st,
    )
    w = jnp.concatenate([u0, (jnp.asarray(q0, dtype) / qscale)[None]])
    e_last = jnp.zeros(st.d + 2, dtype).at[-1].set(1.0)
    border = _fold_border(system, w, c, fs, qscale)
    # the located fold to the augmented system's accuracy, the second parameter held
    w, ok, _ = _fold_correct(system, w, e_last, c, fs, qscale, border, tol, int(max_newton))
    if not bool(ok):
        raise ContinuationError(f"continue_fold: the fold at {st.selectors[0]} = {fold.param} did not converge")
    t, border, mult, state, period, p = _fold_point(system, w, direction * e_last, c, fs, qscale, border)
    rows = [_fold_row(p, q0, period, state, mult)]
    h, attempts, end = float(step), 0, BranchStatus.BUDGET
    while len(rows) < max_points and attempts < 4 * max_points:
        attempts += 1
        w_pred = w + h * t
        w_new, ok, newton_steps = _fold_correct(system, w_pred, t, c, fs, qscale, border, tol, int(max_newton))
        ok = bool(ok) and float(jnp.linalg.norm(w_new - w_pred)) < 2.0 * h
        if ok:
            t_new, border_new, mult, state, period, p = _fold_point(system, w_new, t, c, fs, qscale, border)
            ok = bool(jnp.all(jnp.isfinite(t_new))) and float(period) > 0 and float(jnp.dot(t_new, t)) > max_turn
        if not ok:
            h *= 0.5
            if h < min_step:
                end = BranchStatus.LOST
                break
            continue
        q = float(w_new[-1] * qscale)
        if not (lo <= q <= hi and flo <= float(p) <= fhi):
            end = BranchStatus.BOUND
            landed = _fold_land(system, w, w_new, t, (lo, hi, flo, fhi), c, fs, qscale, border, tol, int(max_newton))
            if landed is not None:
                rows.append(landed)
            break
        w, t, border = w_new, t_new, border_new
        rows.append(_fold_row(p, q, period, state, mult))
        h = min(h * (grow if int(newton_steps) <= 3 else 1.0), max_step)
    first, sec, per, states, mults, status = (np.array(v) for v in zip(*rows, strict=True))
    status[-1] = end
    return FoldCurve(
        first=first,
        second=sec,
        period=per,
        state=states.reshape((len(rows),) + st.state_shape),
        multipliers=mults,
        status=status.astype(np.int32),
    )


# ----------------------------------------------------------------------------- Hopf points of equilibria


def _equilibrium(f, y0, tol, max_newton):
    sol = optx.root_find(lambda y, _: f(y), optx.Newton(rtol=tol, atol=tol), y0, max_steps=max_newton, throw=False)
    return sol.value, sol.result == optx.RESULTS.successful


def _hopf_test(system, selectors, y, p, tol, max_newton):
    """Equilibrium at ``p`` from ``y``, and the largest real part among the complex eigenvalues
    of its Jacobian (NaN without a complex pair)."""
    s = _set(system, selectors, p)
    f = _field_fn(s)
    y_eq, ok = _equilibrium(f, y, tol, max_newton)
    eig = _eigvals(jax.jacfwd(f)(y_eq))
    is_complex = jnp.abs(jnp.imag(eig)) > 1e-8 * (1 + jnp.abs(eig))
    re = jnp.where(is_complex, jnp.real(eig), -jnp.inf)
    best = jnp.max(re)
    return y_eq, jnp.where(ok & jnp.isfinite(best), best, jnp.nan)


def find_hopf(
    system,
    equilibrium,
    param: str | Callable | Sequence,
    bounds: tuple[float, float],
    *,
    num: int = 41,
    iterations: int = 50,
    tol: float | None = None,
    max_newton: int = 30,
) -> list[Hopf]:
    """Hopf points of an equilibrium of ``system`` (a :class:`~cpgjax.limit_cycle.Field` or a
    :class:`~cpgjax.network.HybridNetwork`, one system) as ``param`` runs over ``bounds``.

    The equilibrium is followed from the guess ``equilibrium`` over ``num`` parameter values
    (Newton, warm-started from the previous value); where the largest real part of a complex
    pair of eigenvalues of the Jacobian changes sign, ``iterations`` bisection steps locate the
    crossing. Each :class:`Hopf` point starts a branch of cycles in :func:`continue_cycle`.
    """
    _check_system(system, "find_hopf")
    if system.batch_shape:
        raise ValueError(f"find_hopf: needs one system, got batch shape {system.batch_shape}")
    selectors = select_parameter(param)
    _check_selectors(system, selectors, ())
    lo, hi = (float(b) for b in bounds)
    if not lo < hi or int(num) != num or num < 2:
        raise ValueError(f"find_hopf: need bounds (low, high) with low < high and num >= 2, got {bounds}, {num}")
    y = jnp.asarray(equilibrium)
    dtype = y.dtype if jnp.issubdtype(y.dtype, jnp.floating) else jnp.float32
    y = y.astype(dtype)
    shape = y.shape
    system = _cast(system, dtype)
    tol = (1e-12 if dtype == jnp.float64 else 1e-6) if tol is None else float(tol)
    ps = jnp.linspace(lo, hi, int(num), dtype=dtype)

    @jax.jit
    def scan(y):
        def step(y, p):
            y_eq, g = _hopf_test(system, selectors, y, p, tol, max_newton)
            return y_eq, (y_eq, g)

        return jax.lax.scan(step, y.reshape(-1), ps)[1]

    @jax.jit
    def bisect(y, a, b, ga):
        def body(_, carry):
            a, b, y = carry
            m = 0.5 * (a + b)
            y_m, gm = _hopf_test(system, selectors, y, m, tol, max_newton)
            same = jnp.sign(gm) == jnp.sign(ga)
            return jnp.where(same, m, a), jnp.where(same, b, m), y_m

        a, b, y = jax.lax.fori_loop(0, iterations, body, (a, b, y))
        p = 0.5 * (a + b)
        s = _set(system, selectors, p)
        f = _field_fn(s)
        y_eq, _ = _equilibrium(f, y, tol, max_newton)
        w, v = jnp.linalg.eig(jax.jacfwd(f)(y_eq))
        j = jnp.argmin(jnp.where(jnp.imag(w) > 0, jnp.abs(jnp.real(w)), jnp.inf))
        return p, y_eq, jnp.imag(w[j]), v[:, j]

    ys, g = scan(y)
    g = np.asarray(g)
    out = []
    for i in range(len(g) - 1):
        if np.isfinite(g[i]) and np.isfinite(g[i + 1]) and g[i] * g[i + 1] < 0:
            p, y_eq, omega, v = bisect(ys[i], ps[i], ps[i + 1], jnp.asarray(g[i], dtype))
            out.append(Hopf(param=p, equilibrium=y_eq.reshape(shape), omega=omega, eigenvector=v))
    return out


# ----------------------------------------------------------------------------- rotation numbers


def _rotation_one_batch(system, y0, cfg: tuple):
    """Rotation numbers of lanes ``y0`` (``(L, 2, n)``) of a batch of networks (lanes first)."""
    cfg = dict(cfg)
    i, j, steps = cfg["numerator"], cfg["denominator"], cfg["steps"]
    lanes = y0.shape[0]
    net = _lanes_last(system, bool(system.batch_shape))
    ref = net.negative if isinstance(net, SwitchedNetwork) else net
    y = jnp.moveaxis(y0.reshape(lanes, -1), 0, -1)  # (d, L)
    dt = cfg["period"] / steps
    n = system.n
    y = _advance(net, y, dt, cfg["settle"] * steps, vector=False)

    def phases(flat):
        x, v = flat[:n], flat[n:]
        k = jnp.array([i, j])
        return jnp.arctan2(-v[k] / ref.Omega[k], x[k] - ref.offset[k])

    def body(carry, _):
        y, last, total = carry
        y = _advance(net, y, dt, 1, vector=False)
        now = phases(y)
        step = jnp.mod(now - last + jnp.pi, 2 * jnp.pi) - jnp.pi
        return (y, now, total + step), None

    start = phases(y)
    (y, _, total), _ = jax.lax.scan(body, (y, start, jnp.zeros_like(start)), None, length=cfg["periods"] * steps)
    rho = total[0] / total[1]
    return jnp.where(jnp.all(jnp.isfinite(y), axis=0), rho, jnp.nan)


@eqx.filter_jit
def _rotation(system, y0, cfg, mesh):
    return map_batch(lambda s, y: _rotation_one_batch(s, y, cfg), mesh, system, y0, in_axes=(0, 0))


def rotation_number(
    system,
    y0,
    *,
    numerator: int,
    denominator: int,
    period: float,
    periods: int = 100,
    settle_periods: int = 100,
    steps_per_period: int = 64,
    mesh: Mesh | None = None,
) -> Array:
    """Rotation numbers of a batch of networks by brute-force simulation: the phase advance of
    oscillator ``numerator`` over that of ``denominator`` in ``periods`` periods of ``period``
    seconds, after ``settle_periods``. Each phase is the angle in the oscillator's phase plane
    ``(theta - theta0, -theta' / Omega)`` (of the ``negative`` set of a switched network),
    unwrapped at every RK4 step. A 1:2 locked knee's phase stays within a bounded distance of
    twice the hip's, so its number is 2 to within ``1 / periods``; a quasi-periodic knee slips by
    ``2 pi (rho - 2) periods`` over the run. Near the tongue's edges the slips slow down, and a
    run of finite length cannot tell the slowest of them from locking.

    ``system`` carries a leading batch axis (one network per lane) and ``y0`` is ``(lanes, 2, n)``;
    with ``mesh`` the lanes are split over its devices. Diverging lanes give NaN.
    """
    if not _is_network(system):
        raise ValueError(f"rotation_number: needs a batch of networks, got {type(system).__name__}")
    if len(system.batch_shape) != 1:
        raise ValueError(f"rotation_number: needs one batch axis, got batch shape {system.batch_shape}")
    y0 = jnp.asarray(y0, system.negative.eps.dtype if isinstance(system, SwitchedNetwork) else system.eps.dtype)
    if y0.shape != system.batch_shape + (2, system.n):
        raise ValueError(f"rotation_number: y0 has shape {y0.shape}; expected {system.batch_shape + (2, system.n)}")
    for name, value in (("numerator", numerator), ("denominator", denominator)):
        if not 0 <= int(value) < system.n:
            raise ValueError(f"rotation_number: {name}={value} is not an oscillator of {system.names}")
    for name, value in (
        ("periods", periods),
        ("settle_periods", settle_periods),
        ("steps_per_period", steps_per_period),
    ):
        if int(value) != value or value < (8 if name == "steps_per_period" else 0) or (name == "periods" and value < 1):
            raise ValueError(f"rotation_number: {name} must be a positive integer (>= 8 steps), got {value}")
    if not period > 0:
        raise ValueError(f"rotation_number: period must be > 0 s, got {period}")
    cfg = (
        ("numerator", int(numerator)),
        ("denominator", int(denominator)),
        ("period", float(period)),
        ("periods", int(periods)),
        ("settle", int(settle_periods)),
        ("steps", int(steps_per_period)),
    )
    return _rotation(system, y0, cfg, mesh)
