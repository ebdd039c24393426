"""Nonlinear sensors: each agent's measurements :math:`y^i_t = h^i(x_t, t) + v^i_t`.

A :class:`Sensor` is one group of the group lasso (one sensor the design decides
to read or skip, as a group of rows of :class:`sparselqg.Observations` is): a
JAX-traceable ``h(x, t) -> (p,)``, its noise covariance and which of its rows are
angles. :class:`NonlinearObservations` holds every agent's sensors, stacks them
(agent i's rows in the order of its sensors) and compiles, once per object, the
batched measurement, innovation and Jacobian; :meth:`NonlinearObservations.linearize`
gives the time-varying :class:`~sparselqg.Observations` about a nominal trajectory,
:math:`C^i_t = \\partial h^i/\\partial x(\\bar x_t, t)`, on which the linear design runs
(:mod:`sparselqg.nonlinear.estimation`); :meth:`NonlinearObservations.linearize_statistically`
the statistical linearisation over the agents' spreads about it (each sensor as it
behaves over them: the regression matrix and the added noise of its residual).

Angles: an angle row's innovation :math:`y - h(\\hat x^-)` is wrapped to
:math:`(-\\pi, \\pi]` (:func:`wrap_angle`), so a bearing measured just across the
cut at :math:`\\pm\\pi` from its prediction gives a small innovation, not one of
about 2π. Built-in bearings are themselves wrapped to :math:`(-\\pi, \\pi]`.

Built-ins: :func:`gps` (a position), :func:`odometry` (speed or velocity
components), :func:`range_bearing` (range and bearing, relative to the observer's
heading, to another robot's position) and :func:`linear` (``h = C x``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property, lru_cache, partial
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_float_array, check_matrix_covariance, is_integer, offsets
from ..errors import DimensionError, NotFiniteError, SparseLQGError
from ..observation import Observations
from ._arguments import check_start, checked_call
from ._jax import require_jax

__all__ = ["Sensor", "gps", "odometry", "range_bearing", "range_to", "linear", "wrap_angle",
           "NonlinearObservations", "REGRESSION_POINTS", "LINEAR_RTOL"]

#: Half the number of sample points of the statistical linearisation (each point is
#: used with its mirror image, so odd moments of the spread vanish exactly).
REGRESSION_POINTS = 2048

#: A sensor whose regression residual is below this fraction of its values at every
#: point is linear over the spread: its first-order Jacobian and no added noise are
#: kept exactly (a linear sensor in nonlinear form gives the linear design bit for bit).
LINEAR_RTOL = 1e-9


# ``Any`` below: a JAX tracer (what h and the innovations see while traced) or a
# numpy-or-JAX array (JAX ships no types this package's checks can read); in the
# checks of a sensor's arguments, as in sparselqg._checks, a value not checked yet.
def wrap_angle(angle: Any) -> Any:
    """``angle`` wrapped to (-π, π] (numpy or JAX arrays alike): π itself stays π,
    -π becomes π."""
    return np.pi - (np.pi - angle) % (2.0 * np.pi)


@dataclass(frozen=True, eq=False)
class Sensor:
    """One sensor: ``h(x, t) -> (p,)`` (JAX-traceable), its noise and its angle rows.

    Attributes
    ----------
    name : str
        How messages and figures name it (unique among one agent's sensors).
    h : callable ``(x, t) -> (p,)``
        The noise-free measurement of the joint state x at step t.
    noise : (p, p) ndarray
        The covariance of its measurement noise, positive definite.
    angles : tuple of int
        The rows of h that are angles (wrapped to (-π, π] in an innovation).
    """

    name: str
    h: Callable[..., Any]
    noise: NDArray[np.float64]
    angles: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise SparseLQGError(f"a sensor's name must be a non-empty string, got {self.name!r}")
        where = f"sensor {self.name!r}"
        if not callable(self.h):
            raise SparseLQGError(f"{where}: h must be a function h(x, t), got {self.h!r}")
        noise = as_float_array(f"{where}: noise", self.noise)
        if noise.ndim != 2 or noise.shape[0] != noise.shape[1] or noise.shape[0] == 0:
            raise DimensionError(f"{where}: noise has shape {noise.shape}, expected a "
                                 "non-empty square (p, p) covariance")
        check_matrix_covariance(f"{where}: noise", noise, strict=True)
        noise.setflags(write=False)
        object.__setattr__(self, "noise", noise)
        if isinstance(self.angles, str) or not isinstance(self.angles, Sequence):
            raise SparseLQGError(f"{where}: angles must be a sequence of row indices, "
                                 f"got {self.angles!r}")
        for row in self.angles:
            if not is_integer(row) or not 0 <= row < noise.shape[0]:
                raise DimensionError(f"{where}: angle row {row!r} is not a row of its "
                                     f"{noise.shape[0]} measurements")
        object.__setattr__(self, "angles", tuple(sorted({int(r) for r in self.angles})))

    @property
    def size(self) -> int:
        """p, the number of rows of h."""
        return self.noise.shape[0]

    def __repr__(self) -> str:
        return f"Sensor({self.name!r}, p={self.size}, angles={self.angles})"


def _indices(what: str, name: str, value: Any,
             count: int | None = None) -> tuple[int, ...]:
    """State indices as a tuple of non-negative ints (``count`` of them, if given)."""
    items = (value,) if is_integer(value) else value
    if isinstance(items, str) or not isinstance(items, Sequence) or not items or any(
            not is_integer(k) or k < 0 for k in items):
        raise SparseLQGError(f"sensor {name!r}: {what} must be non-negative state indices, "
                             f"got {value!r}")
    if count is not None and len(items) != count:
        raise DimensionError(f"sensor {name!r}: {what} must name {count} state indices, "
                             f"got {value!r}")
    return tuple(int(k) for k in items)


def _sigmas(what: str, name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    """Standard deviations, one number for every row or one per row, each > 0."""
    arr = np.atleast_1d(as_float_array(f"sensor {name!r}: {what}", value))
    if arr.ndim != 1 or arr.size not in (1, size):
        raise DimensionError(f"sensor {name!r}: {what} must be one number or {size}, got "
                             f"{value!r}")
    if not (np.isfinite(arr) & (arr > 0)).all():
        raise SparseLQGError(f"sensor {name!r}: {what} must be positive numbers, got {value!r}")
    return np.broadcast_to(arr, (size,))


def _read(x: Any, indices: tuple[int, ...]) -> Any:
    """``x[indices]``, refusing an index beyond the state (JAX would clamp it silently;
    the state's size is known while tracing)."""
    if max(indices) >= x.shape[-1]:
        raise IndexError(f"state index {max(indices)} is beyond the joint state's "
                         f"{x.shape[-1]} components")
    return x[np.array(indices)]


def _components(indices: tuple[int, ...]) -> Callable[[Any, Any], Any]:
    """``h(x, t) = x[indices]``."""
    def h(x: Any, t: Any) -> Any:
        return _read(x, indices)
    return h


def gps(position: Sequence[int] = (0, 1), sigma: float = 1.0, name: str = "gps") -> Sensor:
    """A position fix: the state components ``position`` (x, y), each with standard
    deviation ``sigma`` (one number or one per component)."""
    idx = _indices("position", name, position, 2)
    return Sensor(name, _components(idx), np.diag(_sigmas("sigma", name, sigma, 2) ** 2))


def odometry(speed: int | Sequence[int] = 3, sigma: float = 1.0,
             name: str = "odometry") -> Sensor:
    """The speed (one state index) or velocity components (several) of a robot, each
    with standard deviation ``sigma`` (one number or one per component)."""
    idx = _indices("speed", name, speed)
    return Sensor(name, _components(idx),
                  np.diag(_sigmas("sigma", name, sigma, len(idx)) ** 2))


def range_bearing(own: Sequence[int] = (0, 1, 2), target: Sequence[int] = (4, 5),
                  sigma_range: float = 1.0,
                  sigma_bearing: float = 0.05, name: str | None = None) -> Sensor:
    """Range and bearing from a robot at ``own`` = (x, y, heading) indices to the
    point at ``target`` = (x, y) indices (another robot):
    :math:`[\\|p_t - p_o\\|, \\mathrm{wrap}(\\mathrm{atan2}(\\Delta y, \\Delta x) - \\theta_o)]`,
    the bearing relative to the observer's heading, in (-π, π] (row 1 an angle).
    Undefined where the two positions coincide (the Jacobian is then refused)."""
    if name is None:
        name = f"range-bearing to x[{target[0]}], x[{target[1]}]" if isinstance(
            target, Sequence) and len(target) == 2 else "range-bearing"
    ox, oy, heading = _indices("own", name, own, 3)
    tx, ty = _indices("target", name, target, 2)
    sr = _sigmas("sigma_range", name, sigma_range, 1)[0]
    sb = _sigmas("sigma_bearing", name, sigma_bearing, 1)[0]
    _, jnp = require_jax()

    def h(x: Any, t: Any) -> Any:
        observer, other = _read(x, (ox, oy, heading)), _read(x, (tx, ty))
        dx, dy = other[0] - observer[0], other[1] - observer[1]
        return jnp.stack([jnp.sqrt(dx**2 + dy**2),
                          wrap_angle(jnp.arctan2(dy, dx) - observer[2])])
    return Sensor(name, h, np.diag([sr**2, sb**2]), angles=(1,))


def range_to(own: Sequence[int] = (0, 1), target: Sequence[int] | None = None, *,
             point: Sequence[float] | None = None, sigma: float = 1.0,
             name: str | None = None) -> Sensor:
    """The distance from a robot at ``own`` = (x, y) indices to another robot at
    ``target`` = (x, y) indices, or to a fixed ``point`` (a landmark):
    :math:`\\|p_t - p_o\\|`, noise σ². A range pins a circle, not a point: where it is an
    agent's only read of a direction its errors can be two-moded, which the default
    design's audit finds (docs/nonlinear_estimation.md). Undefined where the two
    positions coincide (the Jacobian is then refused)."""
    label = "range_to" if name is None else f"sensor {name!r}"
    if (target is None) == (point is None):
        raise SparseLQGError(f"{label}: give one of target= (another robot's state "
                             "indices) or point= (a fixed position)")
    _, jnp = require_jax()
    if target is not None:
        tx, ty = _indices("target", label, target, 2)
        name = f"range to x[{tx}], x[{ty}]" if name is None else name

        def where(x: Any) -> Any:
            return _read(x, (tx, ty))
    else:
        fixed = np.asarray(as_float_array(f"{label}: point", point))
        if fixed.shape != (2,) or not np.isfinite(fixed).all():
            raise SparseLQGError(f"{label}: point must be two finite numbers (x, y), got "
                                 f"{point!r}")
        name = f"range to ({fixed[0]:g}, {fixed[1]:g})" if name is None else name

        def where(x: Any) -> Any:
            return jnp.asarray(fixed)
    ox, oy = _indices("own", name, own, 2)
    s = _sigmas("sigma", name, sigma, 1)[0]

    def h(x: Any, t: Any) -> Any:
        observer, other = _read(x, (ox, oy)), where(x)
        return jnp.sqrt((other[0] - observer[0]) ** 2 + (other[1] - observer[1]) ** 2)[None]
    return Sensor(name, h, np.array([[s**2]]))


def linear(C: ArrayLike, noise: Any, name: str = "linear") -> Sensor:
    """``h(x, t) = C x``: a linear sensor, (p, n) C, (p, p) noise."""
    _, jnp = require_jax()
    C = as_float_array(f"sensor {name!r}: C", C)
    if C.ndim != 2:
        raise DimensionError(f"sensor {name!r}: C has shape {C.shape}, expected (p, n)")
    Cj = jnp.asarray(C)

    def h(x: Any, t: Any) -> Any:
        return Cj @ x
    sensor = Sensor(name, h, noise)
    if sensor.size != C.shape[0]:
        raise DimensionError(f"sensor {name!r}: C has {C.shape[0]} rows but its noise is "
                             f"{sensor.size} × {sensor.size}")
    return sensor


class _Kernels:
    """Every agent's stacked h and its compiled batched functions (inputs with a
    leading batch axis, one step index per row); ``sensors``, each sensor's h
    compiled alone (:meth:`NonlinearObservations.check_point`'s). An agent's are
    shared by every NonlinearObservations that gives it the same sensors' functions
    and angle rows (:func:`_agent_kernels`), so that sensing that differs in one
    agent's sensors (an audit's candidates, a sweep's tasks) compiles only that
    agent's."""

    def __init__(self, sensing: NonlinearObservations):
        self.sensors = [tuple(_jitted(s.h) for s in own) for own in sensing.sensors]
        agents = [_agent_kernels(tuple(s.h for s in own), sum(s.size for s in own),
                                 sensing.angle_rows(i))
                  for i, own in enumerate(sensing.sensors)]
        self.h = [a.h for a in agents]
        self.residual = [a.residual for a in agents]
        self.measure = [a.measure for a in agents]
        self.jacobian = [a.jacobian for a in agents]
        self.innovation = [a.innovation for a in agents]


@dataclass(frozen=True)
class _AgentKernels:
    """One agent's stacked h, its innovation and their compiled batched forms."""

    h: Callable[[Any, Any], Any]
    residual: Callable[[Any, Any, Any], Any]
    measure: Callable[..., Any]
    jacobian: Callable[..., Any]
    innovation: Callable[..., Any]


@lru_cache(maxsize=64)
def _agent_kernels(functions: tuple[Callable[[Any, Any], Any], ...], size: int,
                   angle_rows: tuple[int, ...]) -> _AgentKernels:
    """The kernels of an agent whose sensors' functions are ``functions`` (by
    identity), stacking ``size`` rows of which ``angle_rows`` are angles: JAX compiles
    once per function object, so one stacked h per agent's sensors compiles once."""
    jax, _ = require_jax()
    h = _stacked(functions)
    mask = np.zeros(size, dtype=bool)
    mask[list(angle_rows)] = True
    residual = _residual(h, mask)
    return _AgentKernels(h, residual, jax.jit(jax.vmap(h)), jax.jit(jax.vmap(jax.jacfwd(h))),
                         jax.jit(jax.vmap(residual)))


@lru_cache(maxsize=256)
def _jitted(function: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """``jax.jit(function)``, once per function."""
    jax, _ = require_jax()
    return jax.jit(function)


def _stacked(functions: Sequence[Callable[..., Any]]) -> Callable[[Any, Any], Any]:
    """One agent's sensors as one function ``(x, t) -> (p_i,)``."""
    _, jnp = require_jax()

    def h(x: Any, t: Any) -> Any:
        return jnp.concatenate([fn(x, t) for fn in functions])
    return h


def _residual(h: Callable[[Any, Any], Any],
              mask: NDArray[np.bool_]) -> Callable[[Any, Any, Any], Any]:
    """``(y, x, t) -> y - h(x, t)``, the rows in ``mask`` wrapped to (-π, π]."""
    _, jnp = require_jax()

    def residual(y: Any, x: Any, t: Any) -> Any:
        d = y - h(x, t)
        return jnp.where(mask, wrap_angle(d), d) if mask.any() else d
    return residual


class NonlinearObservations:
    """Every agent's nonlinear sensors.

    Parameters
    ----------
    sensors : sequence of N sequences of :class:`Sensor`
        ``sensors[i]`` are agent i's sensors; each is one group of the group
        lasso, its rows of :math:`y^i` in this order.

    Attributes
    ----------
    sensors : tuple of tuple of Sensor
    groups : list of tuple of int
        Each agent's sensor sizes (as :class:`~sparselqg.Observations` has them).
    names : list of list of str

    The compiled functions are built on first use (:attr:`kernels`) and compiled
    on their first call; every method takes one state ``(n,)`` or a batch
    ``(..., n)`` with the step ``t`` (one index, or one per state).
    """

    def __init__(self, sensors: Sequence[Sequence[Sensor]]) -> None:
        require_jax()
        if isinstance(sensors, Sensor) or isinstance(sensors, str) or not isinstance(
                sensors, Sequence) or not sensors:
            raise DimensionError("sensors must be a list with one list of Sensors per agent, "
                                 f"got {sensors!r}")
        agents = []
        for i, own in enumerate(sensors):
            if isinstance(own, Sensor) or isinstance(own, str) or not isinstance(own, Sequence):
                raise DimensionError(f"sensors[{i}] must be agent {i}'s list of Sensors, got "
                                     f"{own!r}")
            if not own:
                raise DimensionError(f"sensors[{i}] is empty: agent {i} has no sensor (every "
                                     "agent needs at least one)")
            for k, s in enumerate(own):
                if not isinstance(s, Sensor):
                    raise SparseLQGError(f"sensors[{i}][{k}] (agent {i}) must be a Sensor "
                                         f"(gps, odometry, range_bearing, linear or "
                                         f"Sensor(...)), got {s!r}")
            seen = [s.name for s in own]
            for k, name in enumerate(seen):
                if name in seen[:k]:
                    raise SparseLQGError(f"agent {i} has two sensors named {name!r} "
                                         f"(sensors {seen.index(name)} and {k})")
            agents.append(tuple(own))
        self.sensors = tuple(agents)
        self.groups = [tuple(s.size for s in own) for own in self.sensors]
        self.names = [[s.name for s in own] for own in self.sensors]

    @property
    def n_agents(self) -> int:
        return len(self.sensors)

    def __repr__(self) -> str:
        return f"NonlinearObservations(N={self.n_agents}, sensors={self.names})"

    def angle_rows(self, i: int) -> tuple[int, ...]:
        """The rows of agent i's stacked measurement that are angles."""
        starts = offsets(self.groups[i])
        return tuple(starts[k].start + r for k, s in enumerate(self.sensors[i])
                     for r in s.angles)

    def noise(self, i: int) -> np.ndarray:
        """V^i, (p_i, p_i): the sensors' noise covariances on the diagonal blocks."""
        from scipy.linalg import block_diag  # on first use: numerics.lapack says why

        return block_diag(*(s.noise for s in self.sensors[i]))

    def with_noise_scaled(self, scale: float) -> NonlinearObservations:
        """The same sensors with every noise covariance times ``scale``² (standard
        deviations times ``scale``), sharing the compiled functions (which do not
        read the noise): a noise sweep compiles once."""
        if not (isinstance(scale, int | float) and np.isfinite(scale) and scale > 0):
            raise SparseLQGError(f"with_noise_scaled: scale must be a positive number, got "
                                 f"{scale!r}")
        out = NonlinearObservations([[Sensor(s.name, s.h, s.noise * scale**2, s.angles)
                                      for s in own] for own in self.sensors])
        if "kernels" in self.__dict__:
            out.__dict__["kernels"] = self.kernels
        return out

    @cached_property
    def kernels(self) -> _Kernels:
        """The compiled functions (``h``, ``residual``: agent i's traceable stacked
        measurement and innovation; ``measure``, ``jacobian``, ``innovation``: their
        jit-compiled batched forms)."""
        return _Kernels(self)

    def check_point(self, x: ArrayLike, t: int = 0) -> None:
        """Evaluate every sensor once at (x, t), compiled (as the design and the closed
        loop trace it): a failure (tracing included), a value that is not a real float64
        array, a wrong shape or a non-finite value is refused naming the agent and the
        sensor (:func:`~sparselqg.nonlinear._arguments.checked_call`)."""
        x = as_float_array("x", x)
        if x.ndim != 1:
            raise DimensionError(f"x has shape {x.shape}, expected one state (n,)")
        step = np.int64(check_start("check_point", t, 0, name="t"))
        for i, own in enumerate(self.sensors):
            for s, h in zip(own, self.kernels.sensors[i], strict=True):
                checked_call(f"agent {i}'s sensor {s.name!r}: h(x, t) at t={step}",
                             partial(h, x, step), (s.size,),
                             f" (its noise is {s.size} × {s.size})")

    def _batch(self, x: ArrayLike, t: ArrayLike
               ) -> tuple[NDArray[np.float64], NDArray[np.int64], tuple[int, ...]]:
        """(b, n) states and (b,) step indices from x (..., n) and t (one index, or
        one per state), and the leading shape to give the answer back."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 0:
            raise DimensionError("x must be a state (n,) or a batch of states (..., n)")
        lead = x.shape[:-1]
        ts = np.broadcast_to(np.asarray(t, dtype=np.int64), lead).reshape(-1)
        return x.reshape(-1, x.shape[-1]), ts, lead

    def measure(self, i: int, x: ArrayLike, t: ArrayLike) -> np.ndarray:
        """h^i(x, t): agent i's sensors stacked, no noise; x (..., n) -> (..., p_i)."""
        xs, ts, lead = self._batch(x, t)
        out = np.asarray(self.kernels.measure[i](xs, ts))
        return out.reshape(*lead, out.shape[-1])

    def jacobian(self, i: int, x: ArrayLike, t: ArrayLike) -> np.ndarray:
        """∂h^i/∂x at (x, t): x (..., n) -> (..., p_i, n)."""
        xs, ts, lead = self._batch(x, t)
        out = np.asarray(self.kernels.jacobian[i](xs, ts))
        return out.reshape(*lead, *out.shape[-2:])

    def innovation(self, i: int, y: ArrayLike, prior: ArrayLike, t: ArrayLike) -> np.ndarray:
        """y - h^i(prior, t), the angle rows wrapped to (-π, π]: y (..., p_i) and prior
        (..., n) with the same leading shape -> (..., p_i)."""
        xs, ts, lead = self._batch(prior, t)
        ys = np.asarray(y, dtype=float)
        if ys.shape[:-1] != lead:
            raise DimensionError(f"y has shape {ys.shape} but prior {np.shape(prior)}: one "
                                 "measurement per state")
        out = np.asarray(self.kernels.innovation[i](ys.reshape(-1, ys.shape[-1]), xs, ts))
        return out.reshape(*lead, out.shape[-1])

    def linearize(self, xs: ArrayLike, start: int = 0) -> Observations:
        """The time-varying :class:`~sparselqg.Observations` about the nominal xs
        (T+1, n): :math:`C^i_t = \\partial h^i/\\partial x(\\bar x_t, start + t)`,
        V^i, the groups and names. A non-finite measurement or Jacobian along the
        nominal is refused naming the agent, the sensor and the step."""
        xs = as_float_array("xs", xs)
        if xs.ndim != 2 or xs.shape[0] < 2:
            raise DimensionError(f"xs has shape {xs.shape}, expected (T+1, n) with T >= 1")
        if not np.isfinite(xs).all():
            raise NotFiniteError("xs (the nominal trajectory) holds NaN or infinity")
        start = check_start("linearize", start, xs.shape[0] - 1)
        self.check_point(xs[0], start)
        times = start + np.arange(xs.shape[0])
        C = []
        for i in range(self.n_agents):
            Ci = np.asarray(self.kernels.jacobian[i](xs, times))
            values = np.asarray(self.kernels.measure[i](xs, times))
            self._check_finite(i, values, "h", start)
            self._check_finite(i, Ci, "the Jacobian of h", start)
            C.append(Ci)
        return Observations(C, [self.noise(i) for i in range(self.n_agents)], self.groups,
                            self.names, horizon=xs.shape[0] - 1)

    def linearize_statistically(self, xs: ArrayLike, spreads: Sequence[Any],
                                start: int = 0) -> Observations:
        """The statistical linearisation of every sensor about the nominal xs (T+1, n)
        over each agent's spread: a time-varying :class:`~sparselqg.Observations` with
        :math:`C^i_t` the regression matrix and :math:`V^i + \\Omega^i_t` the noise.

        ``spreads[i] = (Sigma_prior, deviation)``, each (T+1, n, n): agent i's prior
        error covariance :math:`\\Sigma^{i-}_t` and the covariance :math:`D^i_t` of its
        prior estimate about the nominal. With :math:`\\hat x = \\bar x_t + d`,
        :math:`x = \\hat x + e`, d ~ N(0, D), e ~ N(0, Σ⁻) independent, the innovation
        the filter forms is :math:`g = h(x) - h(\\hat x)` (angle rows wrapped) plus the
        noise; its least-squares regression on the error over deterministic sample points
        (a scrambled Sobol sequence mapped to normals, each with its mirror image),

        .. math::

            C = \\textstyle\\sum_k g_k e_k^\\top (\\sum_k e_k e_k^\\top)^{-1},\\qquad
            \\Omega = \\frac1S\\sum_k r_k r_k^\\top,\\quad r_k = g_k - C e_k,

        gives the gain's sensor as it behaves over the spread and the covariance of what
        the regression leaves (the residual's second moment about zero, so its mean, the
        curvature's bias, counts as noise too). A sensor whose residual is round-off
        (:data:`LINEAR_RTOL`) keeps its Jacobian at the nominal and no added noise.
        """
        xs = as_float_array("xs", xs)
        first_order = self.linearize(xs, start)          # checks xs and start
        times = start + np.arange(xs.shape[0])
        if len(spreads) != self.n_agents:
            raise DimensionError(f"spreads has {len(spreads)} entries, expected one per agent "
                                 f"({self.n_agents})")
        C, V = [], []
        for i, (prior, deviation) in enumerate(spreads):
            Ci, Omega = self._regression(i, xs, times, prior, deviation,
                                         first_order.C[i])
            C.append(Ci)
            V.append(self.noise(i) + Omega)
        return Observations(C, V, self.groups, self.names, horizon=xs.shape[0] - 1)

    def _regression(self, i: int, xs: NDArray[np.float64], times: NDArray[np.int64],
                    prior: ArrayLike, deviation: ArrayLike, jacobian: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Agent i's (T+1, p_i, n) regression matrices and (T+1, p_i, p_i) residual
        covariances (:meth:`linearize_statistically`)."""
        steps, n = xs.shape
        z = _regression_normals(2 * n)                                   # (S, 2n)
        e = z[:, :n] @ np.swapaxes(_root(prior), -1, -2)                 # (T+1, S, n)
        estimate = xs[:, None] + z[:, n:] @ np.swapaxes(_root(deviation), -1, -2)
        where = np.repeat(times, z.shape[0])
        g = self.innovation(i, self.measure(i, (estimate + e).reshape(-1, n), where),
                            estimate.reshape(-1, n), where).reshape(steps, z.shape[0], -1)
        et = np.swapaxes(e, -1, -2)
        # the normal equations, a pseudo-inverse where the spread is singular
        C = np.swapaxes(np.linalg.pinv(et @ e, hermitian=True) @ (et @ g), -1, -2)
        r = g - e @ np.swapaxes(C, -1, -2)
        Omega = np.swapaxes(r, -1, -2) @ r / z.shape[0]
        for rows in offsets(self.groups[i]):
            if (np.abs(r[..., rows]).max() <= LINEAR_RTOL * np.abs(g[..., rows]).max()):
                C[:, rows], Omega[:, rows, :], Omega[:, :, rows] = jacobian[:, rows], 0.0, 0.0
        return C, 0.5 * (Omega + np.swapaxes(Omega, -1, -2))

    def _check_finite(self, i: int, values: NDArray[np.float64], what: str, start: int) -> None:
        """Refuse (T+1, p_i, ...) values with NaN or inf, naming the sensor and step."""
        bad = ~np.isfinite(values.reshape(values.shape[0], values.shape[1], -1)).all(axis=2)
        if bad.any():
            t, row = (int(k) for k in np.argwhere(bad)[0])
            k = next(k for k, sl in enumerate(offsets(self.groups[i])) if sl.start <= row < sl.stop)
            raise NotFiniteError(f"agent {i}'s sensor {self.sensors[i][k].name!r}: {what} at the "
                                 f"nominal's step t={start + t} holds NaN or inf")


@lru_cache(maxsize=8)
def _regression_normals(dim: int) -> np.ndarray:
    """(2·REGRESSION_POINTS, dim) standard normal points, each with its mirror image:
    a scrambled Sobol sequence (fixed seed: the design is deterministic) mapped by the
    normal's quantile function."""
    from scipy.stats import norm, qmc
    u = qmc.Sobol(dim, scramble=True, seed=0).random(REGRESSION_POINTS)
    z = norm.ppf(u)
    out = np.concatenate([z, -z])
    out.setflags(write=False)
    return out


def _root(covs: ArrayLike) -> NDArray[np.float64]:
    """(T+1, n, n) square roots L L^T = S of symmetric matrices, their negative
    eigenvalues (round-off, or a difference of covariances) clipped to zero."""
    covs = np.asarray(covs, dtype=float)
    eigval, eigvec = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, -1, -2)))
    return eigvec * np.sqrt(np.clip(eigval, 0.0, None))[..., None, :]
