"""Each agent's individual observation model (paper, eq. ind_obs).

:math:`y^i_t = C^i_t x_t + v^i_t`, :math:`v^i_t \\sim \\mathcal N(0, V^i_t)`,
independent across agents (convention 3). The rows of :math:`y^i` are cut into
:math:`P_i` contiguous sensor groups, one per sensor.
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import (
    as_float_array,
    check_covariance,
    check_dims,
    check_fits_in_memory,
    check_horizon,
    check_per_agent,
    check_shape,
    offsets,
    time_series,
)
from .errors import DimensionError, SparseLQGError
from .numerics import hash_array

__all__ = ["Observations"]


#: Where ``sensor_targets`` goes, for one given to :class:`Observations`.
SENSOR_TARGETS_HERE = (
    "Observations takes no sensor_targets (a scenario file's [observations] table "
    "holds them, but in Python they belong to what reads them): give them to "
    "ControlAdaptiveRegularization(L1, L2, sensor_targets=...) or to "
    "sparselqg.scenarios.Scenario(..., sensor_targets=...)")


def _steps_message(name: str, steps: int, expected: int) -> str:
    return (f"{name} has {steps} time steps, expected {expected} (T+1 for the horizon "
            f"T={expected - 1})")


def _sensor_names(agent: int, names: object, n_sensors: int) -> list[str]:
    """Agent ``agent``'s sensor names: ``n_sensors`` strings, kept as given (a figure
    draws a name whose ``$...$`` is not mathtext as typed: ``studies.plots.drawn``)."""
    if isinstance(names, str) or not isinstance(names, Sequence | np.ndarray):
        raise DimensionError(f"names[{agent}] must be a list of sensor names (one string per "
                             f"sensor), got {names!r}")
    if len(names) != n_sensors:
        raise DimensionError(f"names[{agent}] has {len(names)} names for {n_sensors} sensors")
    for rho, name in enumerate(names):
        where = f"names[{agent}][{rho}] (agent {agent}, sensor {rho})"
        if not isinstance(name, str):
            raise DimensionError(f"{where} must be a string, got {name!r}")
    return [str(name) for name in names]


class Observations:
    """Every agent's observation matrices, noise covariances and sensor groups.

    Parameters
    ----------
    C : sequence of N arrays, each (p_i, n) or (T+1, p_i, n)
    V : sequence of N arrays, each (p_i, p_i) or (T+1, p_i, p_i), positive definite
    groups : sequence of N sequences of int
        ``groups[i]`` are the sizes of the contiguous row blocks of y^i, one per
        sensor; they must add up to p_i.
    names : sequence of N sequences of str, optional
        Sensor names (default ``"s0", "s1", ...``).
    horizon : int, optional
        T. Optional: where every C and V is constant and no horizon is given, they
        are constant over any horizon (``horizon`` is None) and the design, the
        simulation and the expected cost broadcast them to the game's (:meth:`over`).
        A time-varying array must have T+1 steps.
    sensor_targets : None
        Not taken here (a scenario file has it under ``[observations]``): the player
        each sensor measures belongs to the regularisation that reads it,
        ``ControlAdaptiveRegularization(L1, L2, sensor_targets=...)``, or to
        ``sparselqg.scenarios.Scenario(..., sensor_targets=...)``. Given, it is
        refused saying so.

    Attributes
    ----------
    C : list of (T+1, p_i, n) arrays (one step, (1, p_i, n), while constant)
    V : list of (T+1, p_i, p_i) arrays (likewise)
    groups : list of tuple of int
    group_slices : list of list of slice
    names : list of list of str

    Examples
    --------
    Two agents, each measuring both carts' positions (two sensors of one row each):

    >>> import numpy as np
    >>> import sparselqg as sl
    >>> C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    >>> obs = sl.Observations(C=[C, C], V=[0.01 * np.eye(2), 0.04 * np.eye(2)],
    ...                       groups=[[1, 1], [1, 1]], names=[["cart 1", "cart 2"]] * 2)
    >>> obs
    Observations(N=2, constant, groups=[(1, 1), (1, 1)])
    >>> obs.names[0], obs.horizon
    (['cart 1', 'cart 2'], None)
    """

    C: list[NDArray[np.float64]]
    V: list[NDArray[np.float64]]
    groups: list[tuple[int, ...]]
    group_slices: list[list[slice]]
    names: list[list[str]]
    _fingerprint: str | None = None      # computed on first use (the arrays are read-only)

    @np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
    def __init__(self, C: Sequence[ArrayLike], V: Sequence[ArrayLike],
                 groups: Sequence[Sequence[int]], names: Sequence[Sequence[str]] | None = None,
                 *, horizon: int | None = None, sensor_targets: None = None) -> None:
        if sensor_targets is not None:
            raise SparseLQGError(SENSOR_TARGETS_HERE)
        Cs = check_per_agent("C", C, None)
        N = len(Cs)
        Vs = check_per_agent("V", V, N)
        gs = check_per_agent("groups", groups, N)
        length = None if horizon is None else check_horizon("horizon", horizon) + 1
        # (name, steps) of the first time-varying array
        self._series: tuple[str, int] | None = None
        for name, items in (("C", Cs), ("V", Vs)):
            for i, item in enumerate(items):
                arr = as_float_array(f"{name}[{i}]", item)
                if arr.ndim == 3:
                    if length is not None and arr.shape[0] != length:
                        raise DimensionError(_steps_message(f"{name}[{i}]", arr.shape[0],
                                                            length))
                    length = arr.shape[0]
                    self._series = self._series or (f"{name}[{i}]", length)
        # constant C and V: one step, broadcast to the game's horizon by over(T)
        steps = 1 if length is None else length
        self.C = [time_series(f"C[{i}]", Cs[i], steps, 2) for i in range(N)]
        n = self.C[0].shape[2]
        self.V = []
        for i in range(N):
            p_i = self.C[i].shape[1]
            if p_i == 0:
                raise DimensionError(f"C[{i}] has no rows: agent {i} has no sensor (every "
                                     "agent needs at least one)")
            check_shape(f"C[{i}]", self.C[i], (steps, p_i, n))
            Vi = time_series(f"V[{i}]", Vs[i], steps, 2)
            check_shape(f"V[{i}]", Vi, (steps, p_i, p_i))
            check_covariance(f"V[{i}]", Vi, strict=True)
            self.V.append(Vi)
        self._constant = length is None
        self.groups = [check_dims(f"groups[{i}]", gs[i], self.C[i].shape[1],
                                  f"the number of rows p_{i} of C[{i}]") for i in range(N)]
        self.group_slices = [offsets(g) for g in self.groups]
        if names is None:
            names = [[f"s{k}" for k in range(len(g))] for g in self.groups]
        names = check_per_agent("names", names, N)
        self.names = [_sensor_names(i, agent_names, len(self.groups[i]))
                      for i, agent_names in enumerate(names)]
        for arr in (*self.C, *self.V):
            arr.setflags(write=False)

    def over(self, horizon: int) -> Observations:
        """These observations over T = ``horizon`` steps: constant ones broadcast to
        T+1 steps (a read-only view, no copy); time-varying ones as they are, which
        must have T+1 steps (an array of another length is refused, naming it, never
        read as another horizon)."""
        T = check_horizon("horizon", horizon)
        if not self._constant:
            if self.horizon != T:
                if self._series is None:        # constant arrays given a horizon=
                    raise DimensionError(f"the observations were given horizon="
                                         f"{self.horizon}, but the game's horizon is T={T}")
                name, steps = self._series
                raise DimensionError(_steps_message(name, steps, T + 1))
            return self
        check_fits_in_memory("C and V", T + 1, sum(a.nbytes for a in (*self.C, *self.V)))
        out = copy.copy(self)
        out.C = [np.broadcast_to(C[0], (T + 1, *C.shape[1:])) for C in self.C]
        out.V = [np.broadcast_to(V[0], (T + 1, *V.shape[1:])) for V in self.V]
        out._constant = False
        out._series = ("C[0]", T + 1)
        out._fingerprint = None          # other arrays: their own hash
        return out

    @property
    def n_agents(self) -> int:
        return len(self.C)

    @property
    def n_states(self) -> int:
        return self.C[0].shape[2]

    @property
    def horizon(self) -> int | None:
        """T (the arrays hold T+1 steps); None for constant C and V given without a
        horizon, which :meth:`over` broadcasts to the game's."""
        return None if self._constant else self.C[0].shape[0] - 1

    def n_sensors(self, agent: int) -> int:
        return len(self.groups[agent])

    @property
    def fingerprint(self) -> str:
        """A hash of every agent's C, V and sensor groups, so that a saved design can
        be checked against the observations it is used with (computed once: the
        arrays are read-only)."""
        if self._fingerprint is None:
            digest = hashlib.blake2b(digest_size=16)
            digest.update(repr(self.groups).encode())
            for arr in (*self.C, *self.V):
                hash_array(digest, arr)
            self._fingerprint = digest.hexdigest()
        return self._fingerprint

    def __repr__(self) -> str:
        steps = "constant" if self._constant else f"T={self.horizon}"
        return f"Observations(N={self.n_agents}, {steps}, groups={self.groups})"
