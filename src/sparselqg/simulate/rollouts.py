"""The rollouts' result: every player's realised cost, the kept trajectories, and
their statistics (the mean and spread over the rollouts, never an overflow of
finite costs).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .._checks import first_non_finite
from ..errors import NotFiniteError, SparseLQGError

if TYPE_CHECKING:
    import xarray

__all__ = ["Rollouts", "KEEPABLE", "cost_mean", "cost_std"]

#: The trajectories :func:`~sparselqg.simulate` can keep.
KEEPABLE = ("x", "x_hat", "u", "y")

#: Players whose mean cost ``repr(Rollouts)`` shows (the rest are counted).
REPR_PLAYERS = 6


def cost_mean(cost: np.ndarray) -> np.ndarray:
    """(N,) the sample mean of each player's cost over the rollouts, ``cost`` (R, N),
    finite wherever the costs are (:func:`_without_overflow`)."""
    return _without_overflow("mean_cost", cost, lambda c: c.mean(axis=0))


def cost_std(cost: np.ndarray) -> np.ndarray:
    """(N,) the sample standard deviation (ddof=1) of each player's cost over the
    rollouts, ``cost`` (R, N); NaN, undefined, for a single rollout. Finite wherever
    the costs are and it is a float (:func:`_without_overflow`)."""
    if cost.shape[0] < 2:
        return np.full(cost.shape[1], np.nan)
    return _without_overflow("std_cost", cost, lambda c: c.std(axis=0, ddof=1))


def _without_overflow(name: str, cost: np.ndarray,
                      statistic: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``statistic(cost)`` (a mean or a spread over axis 0, of the units of ``cost``),
    computed as numpy does (the same bits) where that is finite; where its sums or
    squares overflow (costs of 4.8e307 each: their sum, or squares of 1e160), on
    each player's costs divided by a power of two near their largest, which is
    exact, then multiplied back.

    Raises :class:`NotFiniteError`, naming ``name`` and the player, where a
    player's costs are not finite or the statistic itself exceeds the floats.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        values = statistic(cost)
        redo = ~np.isfinite(values)
        if redo.any():
            _, exponent = np.frexp(np.max(np.abs(cost), axis=0))
            rescaled = np.ldexp(statistic(np.ldexp(cost, -exponent)), exponent)
            values = np.where(redo, rescaled, values)
    bad = first_non_finite(values)
    if bad is not None:
        i = bad[0]
        if not np.isfinite(cost[:, i]).all():
            raise NotFiniteError(f"{name}: player {i}'s realised costs hold NaN or inf")
        raise NotFiniteError(f"{name} of player {i} exceeds the largest float (about "
                             "1.8e308): its realised costs spread too far for double precision")
    return values


class Rollouts(NamedTuple):
    """Monte Carlo rollouts of the game (batch first).

    Attributes
    ----------
    cost : (R, N) ndarray
        Player i's realised cost in rollout r, in the game's convention (see
        :class:`~sparselqg.game.LQGame`; with a scenario's constants this is the
        paper's printed :math:`J^i`, convention 17).
    x : (R, T+1, n) ndarray or None
        The true joint state.
    x_hat : (R, T+1, N, n) ndarray or None
        Every agent's posterior estimate :math:`\\hat x^i_t` (after the measurement
        update at t).
    u : (R, T, m) ndarray or None
        The applied joint control :math:`u_t` (eq. actual_control).
    y : list of N (R, T+1, p_i) ndarrays, or None
        Every agent's measurements.

    A trajectory not named in ``keep`` is ``None``.
    """

    cost: NDArray[np.float64]
    x: NDArray[np.float64] | None = None
    x_hat: NDArray[np.float64] | None = None
    u: NDArray[np.float64] | None = None
    y: list[NDArray[np.float64]] | None = None

    @property
    def n_rollouts(self) -> int:
        return self.cost.shape[0]

    @property
    def mean_cost(self) -> NDArray[np.float64]:
        """(N,) sample mean of each player's realised cost (never an overflow of
        finite costs: :func:`cost_mean`)."""
        return cost_mean(self.cost)

    @property
    def std_cost(self) -> NDArray[np.float64]:
        """(N,) sample standard deviation (ddof=1); NaN, undefined, for a single rollout."""
        return cost_std(self.cost)

    @property
    def sem_cost(self) -> NDArray[np.float64]:
        """(N,) standard error of ``mean_cost``, ``std_cost / sqrt(R)`` (NaN for one rollout)."""
        return self.std_cost / np.sqrt(self.n_rollouts)

    def kept(self) -> tuple[str, ...]:
        """The trajectories kept (``simulate``'s ``keep``), in :data:`KEEPABLE`'s order."""
        return tuple(key for key in KEEPABLE if getattr(self, key) is not None)

    def to_dict(self) -> dict[str, Any]:
        """``{"cost": (R, N), and each kept trajectory by name}``: the arrays
        themselves (``y`` a list of N arrays), for ``numpy.savez`` or another
        language's reader."""
        return {"cost": self.cost, **{key: getattr(self, key) for key in self.kept()}}

    def to_pandas(self, what: Literal["cost", "trajectories"] = "cost") -> Any:
        """A pandas DataFrame (pandas is needed, not a dependency of sparselqg).

        Parameters
        ----------
        what : {"cost", "trajectories"}
            ``"cost"``: one row per rollout (index ``rollout``), one column per
            player. ``"trajectories"``: one row per rollout and step (index
            ``(rollout, t)``, t = 0..T), the kept trajectories' entries as columns
            ``x[k]``, ``u[k]`` (NaN at t = T, where no control is applied),
            ``y[i][k]`` (agent i's measurement k) and ``x_hat[i][k]`` (agent i's
            estimate of entry k), as python-control's ``TimeResponseData.to_pandas``
            names its signals.

        Raises
        ------
        MissingDependencyError
            pandas is not installed.
        SparseLQGError
            ``what`` is neither, or no trajectory was kept.
        """
        from .._frames import control_through_T, signal_columns, table

        if what == "cost":
            players: dict[Any, np.ndarray] = {i: self.cost[:, i]
                                              for i in range(self.cost.shape[1])}
            frame = table("Rollouts.to_pandas", {"rollout": self.n_rollouts}, players)
            frame.columns.name = "player"
            return frame
        if what != "trajectories":
            raise SparseLQGError(f"what must be 'cost' or 'trajectories', got {what!r}")
        if not self.kept():
            raise SparseLQGError("these rollouts kept no trajectory: simulate with keep=('x', "
                                 "'x_hat', 'u', 'y') or some of them to tabulate them")
        u = None if self.u is None else control_through_T(self.u)
        columns = {}
        for name, values in (("x", self.x), ("u", u)):
            if values is not None:
                columns.update(signal_columns(name, values))
        for i, y in enumerate(self.y or []):
            columns.update(signal_columns(f"y[{i}]", y))
        if self.x_hat is not None:
            for i in range(self.x_hat.shape[2]):
                columns.update(signal_columns(f"x_hat[{i}]", self.x_hat[:, :, i]))
        steps = len(next(iter(columns.values()))) // self.n_rollouts
        return table("Rollouts.to_pandas", {"rollout": self.n_rollouts, "t": steps}, columns)

    def to_xarray(self) -> xarray.Dataset:
        """An ``xarray.Dataset`` (xarray is needed, not a dependency of sparselqg):
        ``cost`` on ``(rollout, player)`` and each kept trajectory, ``x`` on
        ``(rollout, t, state)``, ``x_hat`` on ``(rollout, t, agent, state)``, ``u`` on
        ``(rollout, t, control)`` (NaN at t = T, where no control is applied, as in
        :meth:`to_pandas`) and ``y`` on ``(rollout, t, agent, measurement)`` (NaN past
        an agent's p_i measurements, the counts in ``n_measurements``); every
        variable has a ``long_name`` (and the paper's ``symbol``).

        Raises
        ------
        MissingDependencyError
            xarray is not installed.
        """
        from .._frames import rollouts_dataset

        return rollouts_dataset(self.to_dict())

    def __repr__(self) -> str:
        # the trajectories' repr would run to millions of characters
        N = self.cost.shape[1]
        shown = [f"{mean:.6g}" + (f" ± {sem:.3g}" if self.n_rollouts > 1 else "")
                 for mean, sem in zip(self.mean_cost[:REPR_PLAYERS],
                                      self.sem_cost[:REPR_PLAYERS], strict=True)]
        more = f", … ({N - REPR_PLAYERS} more)" if N > REPR_PLAYERS else ""
        kept = ", ".join(self.kept()) or "costs only"
        error = " ± sem" if self.n_rollouts > 1 else ""
        return (f"Rollouts(R={self.n_rollouts}, N={N}, kept: {kept}; mean cost{error} "
                f"[{', '.join(shown)}{more}])")

    def _repr_html_(self) -> str:
        """A notebook's table: each player's mean cost, its standard deviation and
        the standard error of the mean."""
        rows = "".join(f"<tr><td>{i}</td><td>{mean:.6g}</td><td>{std:.4g}</td>"
                       f"<td>{sem:.4g}</td></tr>"
                       for i, (mean, std, sem) in enumerate(zip(
                           self.mean_cost, self.std_cost, self.sem_cost, strict=True)))
        return (f"<p><b>Rollouts</b>: R = {self.n_rollouts}, N = {self.cost.shape[1]}, "
                f"kept: {', '.join(self.kept()) or 'costs only'}</p><table><tr>"
                f"<th>player</th><th>mean cost</th><th>std</th><th>sem</th></tr>{rows}"
                "</table>")
