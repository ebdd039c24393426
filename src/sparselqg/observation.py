"""Each agent's individual observation model (paper, eq. ind_obs).

:math:`y^i_t = C^i_t x_t + v^i_t`, :math:`v^i_t \\sim \\mathcal N(0, V^i_t)`,
independent across agents (NOTES 3). The rows of :math:`y^i` are cut into
:math:`P_i` contiguous sensor groups, one per sensor.
"""

from __future__ import annotations

import numpy as np

from ._checks import (
    check_covariance,
    check_dims,
    check_horizon,
    check_per_agent,
    check_shape,
    offsets,
    time_series,
)
from .errors import DimensionError

__all__ = ["Observations"]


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
        T. Needed when every C and V is constant; otherwise inferred.

    Attributes
    ----------
    C : list of (T+1, p_i, n) arrays
    V : list of (T+1, p_i, p_i) arrays
    groups : list of tuple of int
    group_slices : list of list of slice
    names : list of list of str
    """

    def __init__(self, C, V, groups, names=None, *, horizon=None):
        Cs = check_per_agent("C", C, None)
        N = len(Cs)
        Vs = check_per_agent("V", V, N)
        gs = check_per_agent("groups", groups, N)
        length = None if horizon is None else check_horizon("horizon", horizon) + 1
        for name, items, inner in (("C", Cs, 2), ("V", Vs, 2)):
            for i, item in enumerate(items):
                arr = np.asarray(item)
                if arr.ndim == inner + 1:
                    if length is not None and arr.shape[0] != length:
                        raise DimensionError(
                            f"{name}[{i}] has {arr.shape[0]} time steps, expected {length} (T+1)"
                        )
                    length = arr.shape[0]
        if length is None:
            raise DimensionError("C and V are constant: pass horizon= (T) to Observations")
        self.C = [time_series(f"C[{i}]", Cs[i], length, 2) for i in range(N)]
        n = self.C[0].shape[2]
        self.V = []
        for i in range(N):
            p_i = self.C[i].shape[1]
            check_shape(f"C[{i}]", self.C[i], (length, p_i, n))
            Vi = time_series(f"V[{i}]", Vs[i], length, 2)
            check_shape(f"V[{i}]", Vi, (length, p_i, p_i))
            check_covariance(f"V[{i}]", Vi, strict=True)
            self.V.append(Vi)
        self.groups = [check_dims(f"groups[{i}]", gs[i], self.C[i].shape[1],
                                  f"the number of rows p_{i} of C[{i}]") for i in range(N)]
        self.group_slices = [offsets(g) for g in self.groups]
        if names is None:
            names = [[f"s{k}" for k in range(len(g))] for g in self.groups]
        names = check_per_agent("names", names, N)
        self.names = []
        for i, agent_names in enumerate(names):
            agent_names = [str(s) for s in agent_names]
            if len(agent_names) != len(self.groups[i]):
                raise DimensionError(
                    f"names[{i}] has {len(agent_names)} names for {len(self.groups[i])} sensors"
                )
            self.names.append(agent_names)
        for arr in (*self.C, *self.V):
            arr.setflags(write=False)

    @property
    def n_agents(self) -> int:
        return len(self.C)

    @property
    def n_states(self) -> int:
        return self.C[0].shape[2]

    @property
    def horizon(self) -> int:
        """T (the arrays hold T+1 steps)."""
        return self.C[0].shape[0] - 1

    def n_sensors(self, agent: int) -> int:
        return len(self.groups[agent])

    def __repr__(self) -> str:
        return f"Observations(N={self.n_agents}, T={self.horizon}, groups={self.groups})"
