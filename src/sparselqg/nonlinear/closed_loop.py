"""The nonlinear closed loop: every agent's extended filter with the designed gains,
played many times (Monte Carlo), and the honest check of the design's linearisation.

Each agent i, at every step t (convention 16; :func:`sparselqg.online.filter_step`,
the one step rule of the online estimator, here on a batch of rollouts):

* reads the sensors scheduled at t only and updates its prior,
  :math:`\\hat x^i_t = \\hat x^{i-}_t + K^i_t[:, \\mathrm{cols}]\\,
  \\nu^i_t[\\mathrm{cols}]`, :math:`\\nu^i_t = y^i_t - h^i(\\hat x^{i-}_t, t)` (angle rows
  wrapped), with :math:`y^i_t = h^i(x_t, t) + v^i_t`, :math:`v^i_t \\sim \\mathcal N(0, V^i)`;
* estimates the joint control :math:`\\hat u^i_t`, the feedback about the nominal at
  its estimate (:meth:`ILQResult.control`), and applies its own player's slice;
* predicts :math:`\\hat x^{i-}_{t+1} = f(\\hat x^i_t, \\hat u^i_t, t)`,

while the true state moves by :math:`x_{t+1} = f(x_t, u_t, t) + w_t`,
:math:`w_t \\sim \\mathcal N(0, W)`, from :math:`x_0 \\sim \\mathcal N(\\bar x_0, \\Sigma_0)`.

:func:`monte_carlo` plays rollouts in chunks, each one compiled program (every
agent's filter, the controls, the dynamics, sensors and costs in one ``lax.scan``
over the steps, vectorised over the rollouts; ``engine="numpy"`` the same step by
step), drawing its random numbers exactly as :func:`sparselqg.simulate` does (the
same streams, calls and order), so a linear game written in nonlinear form gives
simulate's numbers.
:func:`consistency` compares each agent's Monte Carlo error with the covariance the
design predicts (NEES against its χ² band); :func:`consistency_sweep` says where, as
a noise grows, the linearisation stops being trustworthy.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NotFiniteError, SparseLQGError
from ..online import FeedbackModel, filter_step
from ..simulate.play import check_count
from ..simulate.rollouts import cost_std
from ..simulate.streams import (
    STREAM_BLOCK,
    block_streams,
    draw_normals,
    noise_steps,
    psd_root,
    root_entropy,
)
from .estimation import GATE_PROBABILITY, check_same_game, design_gates, design_iterations
from .fused import (
    ChunkPlay,
    Gate,
    Tallies,
    batched_game,
    chunk_blocks,
    fused_program,
    play_fused,
)
from .iterated import IteratedUpdate, gauss_newton

if TYPE_CHECKING:
    from .estimation import NonlinearDesign
    from .game import NonlinearGame
    from .ilq import ILQResult
    from .sensors import NonlinearObservations

__all__ = ["NonlinearModel", "NonlinearMonteCarlo", "Consistency", "monte_carlo",
           "consistency", "consistency_sweep", "DEFAULT_CHUNK", "KEEPABLE",
           "OUTLYING_PROBABILITY", "NEES_TOLERANCE", "ENGINES"]

#: Rollouts played at once unless ``chunk`` says otherwise (a multiple of
#: :data:`sparselqg.simulate.STREAM_BLOCK`, whose blocks of rollouts share a stream).
DEFAULT_CHUNK = STREAM_BLOCK

#: The ways :func:`monte_carlo` plays a chunk of rollouts.
ENGINES = ("fused", "numpy")

#: The trajectories :func:`monte_carlo` can keep.
KEEPABLE = ("x", "x_hat", "u")

#: A rollout is outlying when its NEES at some step exceeds the χ²_n quantile of this
#: probability (a consistent Gaussian estimator: about 1e-6 (T+1) of the rollouts).
OUTLYING_PROBABILITY = 1.0 - 1e-6

#: The average NEES over n that a consistent design's steps should lie within: a
#: measure that, unlike the χ² band (±1.8 % at 2,048 rollouts and n = 12), does not
#: tighten with the number of rollouts.
NEES_TOLERANCE = (0.8, 1.25)


class NonlinearModel(FeedbackModel):
    """Agent i's model of a nonlinear game: the feedback about the nominal (written
    ``u = -Γ_t x - α_t``, :meth:`ILQResult.absolute_strategy`), the dynamics f, its
    sensors h and their noise, and the game's W. Every method takes a batch
    ``(b, n)`` or one state ``(n,)``; the step index seen by f and h is
    ``result.start + t``. With a ``gate`` (:func:`design_gates`) its innovations are
    gated; with ``iterated`` (:func:`design_iterations`) its updates are iterated where
    a nonlinear sensor is read (:mod:`sparselqg.nonlinear.iterated`)."""

    def __init__(self, result: ILQResult, game: NonlinearGame, sensing: NonlinearObservations,
                 agent: int, gate: Gate | None = None,
                 iterated: IteratedUpdate | None = None) -> None:
        super().__init__(*result.absolute_strategy())
        self.start, self.sensing, self.agent, self.gate = result.start, sensing, agent, gate
        self.iterated = iterated
        self.compiled = batched_game(game)
        n = game.n_states
        self.W = np.zeros((n, n)) if game.W is None else np.asarray(game.W, dtype=float)

    def predict(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        batch = np.atleast_2d(x)
        out = np.asarray(self.compiled.step(batch, np.atleast_2d(u), self.start + t))
        return out if x.ndim == 2 else out[0]

    def innovation(self, t: int, y: np.ndarray, prior: np.ndarray) -> np.ndarray:
        innovation = self.sensing.innovation(self.agent, y, prior, self.start + t)
        return innovation if self.gate is None else self.gate.apply(t, innovation)

    def refine(self, t: int, y: np.ndarray, prior: np.ndarray, x_hat: np.ndarray,
               columns: np.ndarray) -> np.ndarray:
        """The iterated update's posterior from the gain step's ``x_hat`` where a
        nonlinear sensor is read at t (:func:`~sparselqg.nonlinear.iterated.gauss_newton`),
        else ``x_hat`` itself; one state or a batch."""
        it = self.iterated
        if it is None or not it.steps[t]:
            return x_hat
        time = self.start + t
        priors, first, reads = (np.atleast_2d(a) for a in (prior, x_hat, y))
        mask = np.isin(np.arange(reads.shape[-1]), columns)
        out = gauss_newton(
            priors, first, reads, mask, it.prior_cov[t], it.noise[t],
            lambda y, x: self.sensing.innovation(self.agent, y, x, time),
            lambda x: self.sensing.jacobian(self.agent, x, time), it.iterations)
        return out if x_hat.ndim == 2 else out[0]

    def dynamics_jacobian(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(self.compiled.state_jacobian(x, u, self.start + t))

    def sensor_jacobian(self, t: int, x: np.ndarray) -> np.ndarray:
        return self.sensing.jacobian(self.agent, x, self.start + t)

    def sensor_noise(self, t: int) -> np.ndarray:
        return self.sensing.noise(self.agent)

    def process_noise(self, t: int) -> np.ndarray:
        return self.W


# ----------------------------------------------------------------------------- Monte Carlo


@dataclass(frozen=True, eq=False)
class NonlinearMonteCarlo:
    """What :func:`monte_carlo` returns.

    Attributes
    ----------
    cost : (R, N) ndarray
        Each player's realised cost (the game's cost functions on the true trajectory).
    error_mean : (N, T+1, n) ndarray
        Each agent's mean posterior error :math:`x_t - \\hat x^i_t` over the rollouts.
    error_cov : (N, T+1, n, n) ndarray
        Its sample covariance (ddof = 1).
    nees : (R, N, T+1) ndarray or None
        Each rollout's normalised estimation error squared
        :math:`e^\\top \\Sigma^{-1} e` under the design's posterior covariance of
        the agent (``design.Sigma_post``; None where the design holds none).
    usage : list of (P_i,) ndarray
        Each sensor's usage, the fraction of the T control steps it is read (the
        design's schedule, convention 13).
    seed : int or list of int
        The entropy the rollouts were drawn from.
    x, x_hat, u : ndarray or None
        The kept trajectories (``keep``): ``x (R, T+1, n)``, ``x_hat (R, T+1, N, n)``,
        ``u (R, T, m)``.
    """

    cost: np.ndarray
    error_mean: np.ndarray
    error_cov: np.ndarray
    nees: np.ndarray | None
    usage: list
    seed: object
    x: np.ndarray | None = None
    x_hat: np.ndarray | None = None
    u: np.ndarray | None = None

    @property
    def n_rollouts(self) -> int:
        return self.cost.shape[0]

    @property
    def mean_cost(self) -> np.ndarray:
        """(N,) each player's mean cost."""
        return self.cost.mean(axis=0)

    @property
    def sem_cost(self) -> np.ndarray:
        """(N,) the standard error of ``mean_cost`` (NaN for one rollout)."""
        return cost_std(self.cost) / np.sqrt(self.n_rollouts)

    def error_second_moment(self) -> np.ndarray:
        """(N, T+1, n, n) :math:`\\mathbb E[e e^\\top]` about zero (the mean included)."""
        R = self.n_rollouts
        mean = self.error_mean
        return (R - 1) / R * self.error_cov + mean[..., :, None] * mean[..., None, :]

    def __repr__(self) -> str:
        shown = ", ".join(f"{m:.6g} ± {s:.3g}" for m, s in zip(self.mean_cost, self.sem_cost,
                                                                strict=True))
        return f"NonlinearMonteCarlo(R={self.n_rollouts}, mean cost ± sem [{shown}])"


def _play(nl_design: NonlinearDesign, game: NonlinearGame, gate: float | None) -> ChunkPlay:
    design, result, sensing = nl_design.design, nl_design.result, nl_design.sensing
    if design.K is None:
        raise SparseLQGError("monte_carlo: the design holds no gains: design it with "
                             "store=('K',) (the default)")
    N, T = sensing.n_agents, nl_design.game.horizon
    groups = [tuple(g) for g in sensing.groups]
    edges = np.cumsum([0] + [sum(g) for g in groups])
    gates = [None] * N if gate is None else design_gates(nl_design, gate)
    iterations = design_iterations(nl_design)
    return ChunkPlay(
        information=_information(design.Sigma_post),
        models=[NonlinearModel(result, game, sensing, i, gates[i], iterations[i])
                for i in range(N)],
        gains=[np.asarray(k) for k in design.K],
        columns=[[np.flatnonzero(np.repeat(design.used[i][t], groups[i])) for t in range(T + 1)]
                 for i in range(N)],
        sensing=sensing, compiled=batched_game(game), start=result.start, T=T,
        x0_mean=np.asarray(nl_design.x0_mean, dtype=float),
        prior_root=psd_root(np.asarray(nl_design.prior_cov, dtype=float)[None])[0].T.copy(),
        # the sensors' own noise: a statistical design's V + Ω models its linearisation's
        # residual, which the true h adds by itself
        V_root=[np.linalg.cholesky(sensing.noise(i)).T for i in range(N)],
        v_slices=[slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)],
        W_root=np.swapaxes(psd_root(np.asarray(nl_design.game.W, dtype=float)), -1, -2),
        control_slices=list(nl_design.game.control_slices), gates=gates)


def _information(Sigma_post: Sequence[ArrayLike] | None) -> NDArray[np.float64] | None:
    """(N, T+1, n, n) the inverses of the predicted posterior covariances, or None
    where there are none or one is singular (then no NEES)."""
    if Sigma_post is None:
        return None
    try:
        return np.linalg.inv(np.stack([np.asarray(s) for s in Sigma_post]))
    except np.linalg.LinAlgError:
        return None


def monte_carlo(nl_design: NonlinearDesign, rollouts: int,
                seed: int | np.random.Generator = 0, *, chunk: int | None = None,
                keep: Sequence[str] = (), game: NonlinearGame | None = None,
                engine: Literal["fused", "numpy"] = "fused",
                gate: float | None = GATE_PROBABILITY) -> NonlinearMonteCarlo:
    """Play the nonlinear closed loop ``rollouts`` times (module docstring).

    Parameters
    ----------
    nl_design : NonlinearDesign
        :func:`~sparselqg.nonlinear.estimation.design_about_nominal`'s design: the
        gains and the schedule, the nominal and its strategy, the sensors, the
        linearised game's W and the sensors' V (for the noise), the prior.
    rollouts : int
    seed : int or numpy.random.Generator
        As :func:`sparselqg.simulate`'s: rollouts ``[b·STREAM_BLOCK, (b+1)·STREAM_BLOCK)``
        draw from the b-th child of ``SeedSequence(seed)``, in simulate's order
        (x_0's normals, then each step's measurement and process normals), so the
        numbers depend on the seed and ``rollouts`` only, not on ``chunk`` (beyond
        the round-off of batches of another size).
    chunk : int, optional
        Rollouts played at once (default :data:`DEFAULT_CHUNK`, rounded up to a
        multiple of ``STREAM_BLOCK``): it bounds the working memory, about
        ``8·chunk·(N+2)·n`` bytes besides the kept trajectories.
    keep : sequence of {"x", "x_hat", "u"}
        Trajectories to return (memory per rollout ``8(T+1)n``, ``8(T+1)Nn``, ``8Tm``).
    game : NonlinearGame, optional
        The game whose dynamics and costs are played (default ``nl_design.nonlinear_game``).
    engine : {"fused", "numpy"}
        ``"fused"``: each chunk one compiled program (every agent's filter, the controls,
        the dynamics, sensors and costs in one ``lax.scan`` over the steps, vectorised over
        the rollouts; the chunk's normals drawn first, from the same streams in the same
        order); ``"numpy"``: step by step, each agent's :func:`sparselqg.online.filter_step`.
        The same numbers to round-off (:data:`ENGINES`).
    gate : float or None
        The probability of every agent's gate on its nonlinear sensors
        (:func:`design_gates`; default :data:`GATE_PROBABILITY`), None for none.

    Returns
    -------
    NonlinearMonteCarlo
    """
    if engine not in ENGINES:
        raise SparseLQGError(f"monte_carlo: engine must be one of {list(ENGINES)}, got "
                             f"{engine!r}")
    rollouts = check_count("rollouts", rollouts)
    chunk = check_count("chunk", DEFAULT_CHUNK if chunk is None else chunk)
    chunk = -(-chunk // STREAM_BLOCK) * STREAM_BLOCK
    keep = (keep,) if isinstance(keep, str) else tuple(keep)
    unknown = [k for k in keep if k not in KEEPABLE]
    if unknown:
        raise SparseLQGError(f"keep names unknown trajectories {unknown}; choose from {KEEPABLE}")
    game = nl_design.nonlinear_game if game is None else game
    if game is None:
        raise SparseLQGError("monte_carlo needs the NonlinearGame: design with "
                             "design_about_nominal(..., game=game) or pass game=")
    if game is not nl_design.nonlinear_game:     # checked by design_about_nominal otherwise
        check_same_game(game, nl_design.result)
        game.check_point(nl_design.x0_mean, nl_design.result.u[0], nl_design.result.start)
    if gate is not None and not (isinstance(gate, float) and 0.0 < gate < 1.0):
        raise SparseLQGError(f"monte_carlo: gate must be a probability in (0, 1) or None, got "
                             f"{gate!r}")
    play = _play(nl_design, game, gate)
    root = root_entropy(seed)
    N, T, n, m = len(play.models), play.T, game.n_states, game.n_controls
    cost = np.empty((rollouts, N))
    nees = None if play.information is None else np.empty((rollouts, N, T + 1))
    sums = np.zeros((N, T + 1, n))
    squares = np.zeros((N, T + 1, n, n))
    shapes = {"x": (rollouts, T + 1, n), "x_hat": (rollouts, T + 1, N, n), "u": (rollouts, T, m)}
    kept = {key: np.empty(shapes[key]) for key in keep}
    tallies = Tallies(cost, nees, kept, sums, squares)
    with np.errstate(over="ignore", invalid="ignore"):     # a divergence is raised below
        if engine == "fused":
            play_fused(_fused(nl_design, game, keep, gate), play, root, chunk, tallies)
        else:
            _play_step_by_step(play, root, chunk, tallies)
    diverged = np.flatnonzero(~np.isfinite(cost).all(axis=1))
    if diverged.size:
        raise NotFiniteError(f"monte_carlo: {diverged.size} of {rollouts} rollouts (the first "
                             f"{diverged[0]}) overflow: the state or an estimate leaves the "
                             "floats; the closed loop is unstable at this noise")
    mean = sums / rollouts
    with np.errstate(invalid="ignore", divide="ignore"):      # one rollout: NaN, undefined
        cov = (squares - rollouts * mean[..., :, None] * mean[..., None, :]) / (rollouts - 1)
    return NonlinearMonteCarlo(cost, mean, 0.5 * (cov + np.swapaxes(cov, -1, -2)), nees,
                               nl_design.design.sensor_usage(), root, **kept)


def _play_step_by_step(play: ChunkPlay, root: int | list[int], chunk: int,
                       tallies: Tallies) -> None:
    """Every chunk of ``chunk`` rollouts by :func:`_play_chunk`, into ``tallies``."""
    rollouts = tallies.cost.shape[0]
    for begin in range(0, rollouts, chunk):
        stop = min(begin + chunk, rollouts)
        tallies.cost[begin:stop] = _play_chunk(
            play, root, begin, stop, tallies.sums, tallies.squares,
            None if tallies.nees is None else tallies.nees[begin:stop],
            {key: value[begin:stop] for key, value in tallies.kept.items()})


def _play_chunk(play: ChunkPlay, root: int | list[int], begin: int, stop: int,
                sums: NDArray[np.float64], squares: NDArray[np.float64],
                nees: NDArray[np.float64] | None,
                kept: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
    """Rollouts ``begin`` to ``stop - 1``: their (rows, N) costs; adds their errors to
    ``sums`` and ``squares`` and writes their NEES and the kept trajectories."""
    blocks, block_rows = chunk_blocks(begin, stop)
    streams = block_streams(root, blocks)
    rows, T, N = stop - begin, play.T, len(play.models)
    x = draw_normals(streams, block_rows, np.empty((rows, play.prior_root.shape[0])))
    x = x @ play.prior_root + play.x0_mean
    priors = [np.broadcast_to(play.x0_mean, x.shape).copy() for _ in range(N)]
    cost = np.zeros((rows, N))
    n_v = play.v_slices[-1].stop
    u = np.empty((rows, sum(s.stop - s.start for s in play.control_slices)))
    for t, noise in enumerate(noise_steps(streams, block_rows, (rows, n_v + play.W_root.shape[1]),
                                           T + 1)):
        xi_v, xi_w = noise[:, :n_v], noise[:, n_v:]
        time = play.start + t
        if "x" in kept:
            kept["x"][:, t] = x
        for i, model in enumerate(play.models):
            y = play.sensing.measure(i, x, time) + xi_v[:, play.v_slices[i]] @ play.V_root[i]
            x_hat, u_hat, priors[i] = filter_step(model, t, priors[i], y, play.gains[i][t],
                                                  play.columns[i][t], T)
            error = x - x_hat
            sums[i, t] += error.sum(axis=0)
            squares[i, t] += error.T @ error
            if nees is not None and play.information is not None:
                nees[:, i, t] = np.einsum("ra,ra->r", error @ play.information[i, t], error)
            if "x_hat" in kept:
                kept["x_hat"][:, t, i] = x_hat
            if u_hat is not None:                                   # eq. actual_control
                u[:, play.control_slices[i]] = u_hat[:, play.control_slices[i]]
        if t == T:
            break
        if "u" in kept:
            kept["u"][:, t] = u
        cost += np.asarray(play.compiled.stage(x, u, time))
        x = np.asarray(play.compiled.step(x, u, time)) + xi_w @ play.W_root[t]
    return cost + np.asarray(play.compiled.terminal(x, play.start + T))


@functools.lru_cache(maxsize=8)
def _fused(nl_design: NonlinearDesign, game: NonlinearGame, keep: tuple[str, ...],
           gate: float | None) -> Callable[..., Any]:
    """The fused program of a design, its game, the trajectories kept and the gate
    (compiled once for each batch size)."""
    return fused_program(_play(nl_design, game, gate), keep)


# ----------------------------------------------------------------------------- consistency


@dataclass(frozen=True, eq=False)
class Consistency:
    """The design's predicted error covariance against the Monte Carlo's, per agent
    and step (:func:`consistency`).

    Attributes
    ----------
    nees : (N, T+1) ndarray
        The average normalised estimation error squared,
        :math:`\\frac1R\\sum_r e_r^\\top \\Sigma^{-1} e_r` with Σ the design's
        posterior covariance of the agent (its block of the stacked covariance).
    band : (2,) ndarray
        The two-sided χ² band of the average NEES for a consistent estimator:
        :math:`\\chi^2_{Rn}` quantiles divided by R.
    inside : (N, T+1) bool ndarray
    fraction : (N,) ndarray
        The fraction of steps whose NEES lies inside the band.
    trace_ratio : (N, T+1) ndarray
        :math:`\\operatorname{tr}\\hat\\Sigma_{MC} / \\operatorname{tr}\\Sigma`, the
        Monte Carlo error covariance's trace over the predicted one's.
    median_nees : (N, T+1) ndarray
        The median over the rollouts of each rollout's NEES: what a few diverging
        rollouts, which dominate the mean and the sample covariance, leave alone.
    median_band : (2,) ndarray
        Its two-sided band of probability ``level`` for a consistent estimator
        (order statistics of :math:`\\chi^2_n`).
    median_fraction : (N,) ndarray
        The fraction of steps whose median NEES lies inside ``median_band``.
    outlying : (N,) ndarray
        The fraction of rollouts whose NEES exceeds the :math:`\\chi^2_n` quantile
        :data:`OUTLYING_PROBABILITY` at some step (divergences; about 1e-6 (T+1)
        for a consistent estimator).
    within : (N,) ndarray
        The fraction of steps whose average NEES lies within :data:`NEES_TOLERANCE`
        times n.
    level : float
    dof : int
        n, the degrees of freedom of one rollout's NEES.
    n_rollouts : int
    """

    nees: np.ndarray
    band: np.ndarray
    inside: np.ndarray
    fraction: np.ndarray
    trace_ratio: np.ndarray
    median_nees: np.ndarray
    median_band: np.ndarray
    median_fraction: np.ndarray
    outlying: np.ndarray
    within: np.ndarray
    level: float
    dof: int
    n_rollouts: int

    @property
    def overall(self) -> float:
        """The fraction of (agent, step) pairs inside the band."""
        return float(self.inside.mean())

    def summary(self) -> dict[str, Any]:
        """Plain numbers for a summary file."""
        return {"level": self.level, "dof": self.dof, "rollouts": self.n_rollouts,
                "band": self.band.tolist(), "fraction_inside": self.fraction.tolist(),
                "overall_inside": self.overall,
                "mean_nees": self.nees.mean(axis=1).tolist(),
                "median_trace_ratio": np.median(self.trace_ratio, axis=1).tolist(),
                "median_band": self.median_band.tolist(),
                "median_fraction_inside": self.median_fraction.tolist(),
                "outlying_fraction": self.outlying.tolist(),
                "within_tolerance": self.within.tolist(),
                "overall_within_tolerance": float(self.within.mean())}


def consistency(nl_design: NonlinearDesign, mc: NonlinearMonteCarlo, *,
                level: float = 0.95) -> Consistency:
    """Is the design's linearisation honest? Per agent and step, the average NEES of
    the Monte Carlo errors under the design's predicted posterior covariance
    (``design.Sigma_post``) against the two-sided χ² band of probability ``level``.

    For a consistent estimator (zero-mean Gaussian errors with the predicted
    covariance) R times the average NEES is :math:`\\chi^2_{Rn}`; a NEES above the
    band says the errors are larger than predicted (the linearisation is
    overconfident), below it that they are smaller. The median NEES over rollouts
    and the fraction of outlying rollouts (``mc.nees``) tell a few divergent
    rollouts, which alone can push the mean out of its band, from an
    overconfident prediction, which moves the median too.
    """
    from scipy.stats import beta, chi2

    if not (isinstance(level, float) and 0.0 < level < 1.0):
        raise SparseLQGError(f"consistency: level must be a number in (0, 1), got {level!r}")
    Sigma = nl_design.design.Sigma_post
    if Sigma is None or mc.nees is None:
        raise SparseLQGError("consistency: the design holds no posterior covariances (design "
                             "it with store=(..., 'Sigma_post'), the default) or one of them "
                             "is singular")
    R, n = mc.n_rollouts, mc.error_mean.shape[-1]
    predicted = np.stack([np.asarray(s) for s in Sigma])              # (N, T+1, n, n)
    moment = mc.error_second_moment()
    nees = np.trace(np.linalg.solve(predicted, moment), axis1=-2, axis2=-1)
    band = np.array([chi2.ppf(0.5 * (1 - level), R * n), chi2.ppf(0.5 * (1 + level), R * n)]) / R
    inside = (nees >= band[0]) & (nees <= band[1])
    ratio = (np.trace(mc.error_cov, axis1=-2, axis2=-1)
             / np.trace(predicted, axis1=-2, axis2=-1))
    median = np.median(mc.nees, axis=0)
    middle = (R + 1) // 2                      # the median's order statistic of R
    median_band = np.asarray(chi2.ppf(beta.ppf([0.5 * (1 - level), 0.5 * (1 + level)], middle,
                                               R + 1 - middle), n))
    median_inside = (median >= median_band[0]) & (median <= median_band[1])
    outlying = (mc.nees > chi2.ppf(OUTLYING_PROBABILITY, n)).any(axis=2).mean(axis=0)
    low, high = NEES_TOLERANCE
    within = ((nees >= low * n) & (nees <= high * n)).mean(axis=1)
    return Consistency(nees, band, inside, inside.mean(axis=1), ratio, median, median_band,
                       median_inside.mean(axis=1), outlying, within, level, n, R)


def consistency_sweep(design_at: Callable[[float], NonlinearDesign], scales: Sequence[float],
                      rollouts: int, seed: int | np.random.Generator = 0, *,
                      level: float = 0.95, trusted: float = 0.8) -> dict[str, Any]:
    """Where the linearisation stops being trustworthy as a noise grows.

    ``design_at(scale) -> NonlinearDesign`` builds the design at each noise scale
    (the caller decides which noise: W, V, the prior or all of them); each is
    played ``rollouts`` times from ``seed`` and checked (:func:`consistency`).
    Returns ``{"scales", "fraction_inside" (per scale, over agents and steps),
    "mean_nees", "first_untrusted"}``: the smallest scale whose fraction inside the
    band falls below ``trusted`` (None if none does).
    """
    fractions, nees = [], []
    for scale in scales:
        nl_design = design_at(scale)
        check = consistency(nl_design, monte_carlo(nl_design, rollouts, seed), level=level)
        fractions.append(check.overall)
        nees.append(float(check.nees.mean()))
    below = [s for s, f in zip(scales, fractions, strict=True) if f < trusted]
    return {"scales": list(scales), "fraction_inside": fractions, "mean_nees": nees,
            "first_untrusted": below[0] if below else None}
