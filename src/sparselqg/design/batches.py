"""The agents in batches of one sensor layout, and the Theorem's bound that a
design collects along its loop.

A step of the design is a few batched calls, one per layout (p and sensor
groups), not one per agent (:func:`agent_batches`). :class:`TheoremBound` keeps
what the Theorem's bound (:func:`sparselqg.theory.bound_from_extremes`) needs:
the extreme eigenvalues of each agent's prior block and of its V.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..observation import Observations
from ..theory import bound_from_extremes

__all__ = ["AgentBatch", "agent_batches", "TheoremBound"]


@dataclass(frozen=True)
class AgentBatch:
    """Agents that share an observation layout (p and sensor groups), processed together."""

    agents: np.ndarray            # indices
    groups: tuple                 # sensor group sizes
    sizes: np.ndarray             # the same, as an int64 array
    col_group: np.ndarray         # the group of each column
    starts: np.ndarray            # first column of each group
    C: list                       # per agent (T+1, p, n)
    V: list
    identity: np.ndarray          # (T+1, k) bool: C^i_t = I
    V_extremes: np.ndarray        # (T+1, k, 2): smallest and largest eigenvalue of V^i_t
    steady: tuple | None = None   # (C, V) stacked once where constant in time (read them only)

    def at(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """The agents' C and V of step t, stacked: (k, p, n), (k, p, p)."""
        if self.steady is not None:
            return self.steady
        return (np.stack([c[t] for c in self.C]), np.stack([v[t] for v in self.V]))


def _eig_extremes(mats: np.ndarray) -> np.ndarray:
    """(smallest, largest) eigenvalue of each step's matrix, (T+1, p, p) -> (T+1, 2)."""
    if mats.strides[0] == 0:                               # one matrix for every step
        ev = np.linalg.eigvalsh(mats[0])
        return np.tile([ev[0], ev[-1]], (mats.shape[0], 1))
    diagonal = np.einsum("tii->ti", mats)
    if np.count_nonzero(mats) == np.count_nonzero(diagonal):  # diagonal matrices
        return np.stack([diagonal.min(axis=1), diagonal.max(axis=1)], axis=1)
    return np.linalg.eigvalsh(mats)[:, [0, -1]]


def _is_identity(mats: np.ndarray) -> np.ndarray:
    """Per step, whether the (T+1, p, n) matrices are the identity."""
    if mats.shape[1] != mats.shape[2]:
        return np.zeros(mats.shape[0], dtype=bool)
    if mats.strides[0] == 0:
        return np.full(mats.shape[0], np.array_equal(mats[0], np.eye(mats.shape[1])))
    return (mats == np.eye(mats.shape[1])).all(axis=(1, 2))


def agent_batches(observations: Observations) -> list[AgentBatch]:
    """Group the agents by observation layout, so that a step is a few batched calls."""
    layout: dict[tuple[int, ...], list[int]] = {}
    for i in range(observations.n_agents):
        layout.setdefault(observations.groups[i], []).append(i)
    batches = []
    for groups, agents in layout.items():
        C = [observations.C[i] for i in agents]
        V = [observations.V[i] for i in agents]
        identity = np.stack([_is_identity(c) for c in C], axis=1)
        extremes = np.stack([_eig_extremes(v) for v in V], axis=1)
        starts = np.concatenate([[0], np.cumsum(groups)[:-1]]).astype(int)
        sizes = np.array(groups, dtype=np.int64)
        steady = None
        if all(x.strides[0] == 0 for x in (*C, *V)):     # one matrix each, broadcast in time
            steady = (np.stack([c[0] for c in C]), np.stack([v[0] for v in V]))
        batches.append(AgentBatch(np.array(agents), groups, sizes,
                                  np.repeat(np.arange(sizes.size), sizes), starts, C, V, identity,
                                  extremes, steady))
    return batches


class TheoremBound:
    """The Theorem's bound per agent and step, from the extreme eigenvalues of the
    prior blocks Σ^{i-}_t (collected during the loop) and of V^i_t; NaN where
    C^i_t ≠ I (convention 12) or no reset threshold applies (sensor schedules)."""

    def __init__(self, batches: list[AgentBatch], T: int, N: int, r_th: float) -> None:
        self.identity = np.zeros((T + 1, N), dtype=bool)
        self.V_extremes = np.full((T + 1, N, 2), np.nan)
        self.n_groups = np.zeros(N, dtype=int)
        for batch in batches:
            self.identity[:, batch.agents] = batch.identity
            self.V_extremes[:, batch.agents] = batch.V_extremes
            self.n_groups[batch.agents] = len(batch.groups)
        self.active = bool(np.isfinite(r_th)) and self.identity.any()
        self.r_th = r_th
        self.Sigma_extremes = np.full((T + 1, N, 2), np.nan)

    def observe(self, t: int, own: np.ndarray) -> None:
        """Record the extreme eigenvalues of step t's prior blocks (N, n, n)."""
        if self.active and self.identity[t].any():
            ev = np.linalg.eigvalsh(own[self.identity[t]])
            self.Sigma_extremes[t, self.identity[t]] = ev[:, [0, -1]]

    def bound(self) -> np.ndarray:
        """(N, T+1)."""
        if not self.active:
            return np.full(self.identity.shape[::-1], np.nan)
        s, v = self.Sigma_extremes, self.V_extremes
        with np.errstate(invalid="ignore"):
            value = bound_from_extremes(s[..., 0], s[..., 1], v[..., 0], v[..., 1], self.r_th,
                                        self.n_groups[None, :])
        return np.where(self.identity, value, np.nan).T
