"""What a design gives (the result types), and what it was made from: a module
that :mod:`sparselqg.reference`, :mod:`sparselqg.saved` and the simulations
import without the design loop.

:class:`EstimatorDesign` holds the gains :math:`K^i_t` of eq. reset_rule, the
agents' own blocks of the stacked covariances (eqs. prior_cov_update and
post_cov_update), the decisions and λ used, and the Theorem's bounds;
:class:`BatchGain` is what a gain chooser returns for a batch of agents at one
step; :func:`made_for` and :func:`check_made_for` tie a design to the game,
strategy, observations and prior it was made from.
"""

from __future__ import annotations

import dataclasses
import hashlib
import html
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..errors import NotFiniteError, SparseLQGError
from ..nash import NashStrategy, strategy_fingerprint
from ..numerics import hash_array

if TYPE_CHECKING:
    import xarray

    from ..game import LQGame
    from ..observation import Observations

__all__ = ["STORABLE", "BatchGain", "EstimatorDesign", "MADE_FOR", "made_for",
           "check_made_for", "stamped", "check_store", "finish", "register_writer",
           "sensor_usage", "overall_usage"]

#: The per-step arrays a design may keep (``store=``).
STORABLE = ("K", "K_star", "Sigma_prior", "Sigma_post")


def sensor_usage(used: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Each agent's fraction of the T control steps at which each sensor is used, of
    its (T+1, P_i) reads ``used`` (convention 13: the last step, where no control
    follows, is not counted)."""
    return [np.asarray(u)[:-1].mean(axis=0) for u in used]


def overall_usage(used: Sequence[np.ndarray]) -> float:
    """The fraction of (agent, sensor, control step) slots of ``used`` read
    (convention 13)."""
    return float(np.concatenate([np.asarray(u)[:-1].ravel() for u in used]).mean())


@dataclass(frozen=True)
class BatchGain:
    """What a gain chooser returns for a batch of k agents at one step."""

    K: np.ndarray                 # (k, n, p) the gains used
    used: np.ndarray              # (k, P) bool: eq. reset_rule took the reset branch
    lam: np.ndarray               # (k, P) regularisation (NaN where none applies)
    K_star: np.ndarray            # (k, n, p) the optimal full-sensor gains
    states: object                # solver state carried to the batch's next step
    handed_back: int = 0          # problems the compiled solver left to the Python one


@dataclass(frozen=True, repr=False)
class EstimatorDesign:
    """The offline estimator design: gains, covariances and decisions over time.

    Attributes
    ----------
    K : list of (T+1, n, p_i) ndarray
        Each agent's gain after the reset rule (``None`` if not stored).
    K_star : list of (T+1, n, p_i) ndarray or None
        The optimal full-sensor gains (stored on request).
    Sigma_prior, Sigma_post : list of (T+1, n, n) ndarray
        Agent i's own blocks of the stacked prior and posterior covariance.
    trace_prior, trace_post, norm_post : (N, T+1) ndarray
        Traces and Frobenius norms of those blocks (always kept).
    used : list of (T+1, P_i) bool ndarray
    lam : list of (T+1, P_i) ndarray
    bound : (N, T+1) ndarray
        The theorem's bound (NaN where :math:`C^i_t \\neq I`).
    guaranteed : (N, T+1) bool ndarray
        Whether :math:`\\max_\\rho \\lambda^{i\\rho}_t` was at most the bound.
    Sigma_stacked_prior, Sigma_stacked_post : (T+1, nN, nN) ndarray or None
        The full stacked covariances, when ``store_stacked=True``.
    r_th : float
    method : str
        A readable description (regularisation, solver, gains).
    engine : str
        The engine that computed it: ``"compiled"``, ``"numpy"`` or ``"reference"``.
    propagation : str
        The covariance formulas it used: ``"dense"`` or ``"structured"``.
    handed_back : int
        How many group-lasso problems the compiled solver handed back to the
        globalised numpy solver (0 for the other engines): a handful at most on
        the formation game; many would mean the compiled path is not doing its job.
    penalty : str
        The group lasso's penalty, ``"paper"`` or ``"whitened"``
        (:func:`design_estimator`); empty for sensor schedules, which have none.
    made_for : dict or None
        The fingerprints of what the design was made from (:func:`made_for`): the
        game, its process noise, the strategy, the observations and the prior, which
        :func:`check_made_for` compares with the objects a design is used with
        (None: a design made by hand, accepted with any).
    """

    K: list[NDArray[np.float64]] | None
    K_star: list[NDArray[np.float64]] | None
    Sigma_prior: list[NDArray[np.float64]] | None
    Sigma_post: list[NDArray[np.float64]] | None
    trace_prior: NDArray[np.float64]
    trace_post: NDArray[np.float64]
    norm_post: NDArray[np.float64]
    used: list[NDArray[np.bool_]]
    lam: list[NDArray[np.float64]]
    bound: np.ndarray
    guaranteed: np.ndarray
    Sigma_stacked_prior: np.ndarray | None = None
    Sigma_stacked_post: np.ndarray | None = None
    r_th: float = float("nan")
    method: str = ""
    engine: str = ""
    propagation: str = ""
    handed_back: int = 0
    penalty: str = ""
    made_for: dict | None = None

    @property
    def n_agents(self) -> int:
        return len(self.used)

    @property
    def horizon(self) -> int:
        return self.used[0].shape[0] - 1

    def sensor_usage(self) -> list[np.ndarray]:
        """Fraction of the T control steps at which each sensor is used (convention 13)."""
        return sensor_usage(self.used)

    def overall_usage(self) -> float:
        """The fraction of (agent, sensor, control step) slots used."""
        return overall_usage(self.used)

    def to_dict(self) -> dict:
        """Every stored field by name (per-agent fields as lists of arrays; a field
        not stored, None, left out): the arrays themselves, not copies."""
        return {field.name: getattr(self, field.name) for field in dataclasses.fields(self)
                if getattr(self, field.name) is not None}

    def to_pandas(self, what: Literal["sensors", "agents"] = "sensors") -> Any:
        """A pandas DataFrame (pandas is needed, not a dependency of sparselqg).

        Parameters
        ----------
        what : {"sensors", "agents"}
            ``"sensors"``: one row per agent, step and sensor (index
            ``(agent, t, sensor)``, t = 0..T), columns ``used`` and ``lam``.
            ``"agents"``: one row per agent and step (index ``(agent, t)``),
            columns ``trace_prior``, ``trace_post``, ``norm_post``, ``bound`` and
            ``guaranteed``.

        Raises
        ------
        MissingDependencyError
            pandas is not installed.
        SparseLQGError
            ``what`` is neither.
        """
        from .._frames import require_pandas, table

        if what == "agents":
            names = ("trace_prior", "trace_post", "norm_post", "bound", "guaranteed")
            return table("EstimatorDesign.to_pandas",
                         {"agent": self.n_agents, "t": self.horizon + 1},
                         {name: getattr(self, name).ravel() for name in names})
        if what != "sensors":
            raise SparseLQGError(f"what must be 'sensors' or 'agents', got {what!r}")
        pandas = require_pandas("EstimatorDesign.to_pandas")
        return pandas.concat(   # agents may have different numbers of sensors
            [table("EstimatorDesign.to_pandas", {"t": used.shape[0], "sensor": used.shape[1]},
                   {"used": used.ravel(), "lam": lam.ravel()})
             for used, lam in zip(self.used, self.lam, strict=True)],
            keys=range(self.n_agents), names=["agent"])

    def to_xarray(self) -> xarray.Dataset:
        """An ``xarray.Dataset`` of the stored arrays (xarray is needed, not a
        dependency of sparselqg): ``used`` and ``lam`` on ``(agent, t, sensor)``;
        ``trace_prior``, ``trace_post``, ``norm_post``, ``bound`` and ``guaranteed`` on
        ``(agent, t)``; ``K`` and ``K_star`` on ``(agent, t, state, measurement)``;
        ``Sigma_prior`` and ``Sigma_post`` on ``(agent, t, state, state_column)``; the
        stacked covariances on ``(t, stacked_state, stacked_state_column)``. An agent
        with fewer sensors or measurements than another is padded (NaN; False in
        ``used``), its counts in ``n_sensors`` and ``n_measurements``. ``r_th``,
        ``method``, ``engine``, ``propagation``, ``handed_back``, ``penalty`` and the
        fingerprints (``made_for_game``, ...) are the attributes; every variable has
        a ``long_name`` (and the paper's ``symbol``).

        Raises
        ------
        MissingDependencyError
            xarray is not installed.
        """
        from .._frames import design_dataset

        return design_dataset(self.to_dict())

    def __repr__(self) -> str:
        engine = f", engine {self.engine}" if self.engine else ""
        return (f"EstimatorDesign({self.method or 'design'}: N={self.n_agents}, "
                f"T={self.horizon}, sensor usage {self.overall_usage():.3f}{engine})")

    def _repr_html_(self) -> str:
        """A notebook's table: each agent's usage of each sensor over the control steps."""
        rows = "".join(
            f"<tr><td>{i}</td>" + "".join(f"<td>{u:.2f}</td>" for u in usage) + "</tr>"
            for i, usage in enumerate(self.sensor_usage()))
        return (f"<p><b>EstimatorDesign</b>: {html.escape(self.method)}; N = {self.n_agents}, "
                f"T = {self.horizon}, engine {html.escape(self.engine or '?')}, sensor usage "
                f"{self.overall_usage():.3f}</p><table><tr><th>agent</th><th colspan="
                f"{max(len(u) for u in self.sensor_usage())}>usage of sensor 0, 1, ...</th>"
                f"</tr>{rows}</table>")

    def save(self, path: Any, *, strategy: NashStrategy | None = None,
             game: LQGame | None = None, observations: Observations | None = None) -> Any:
        """Write this design (and optionally its strategy) to an ``.npz`` file, with
        the game's and observations' fingerprints and what an online estimator
        needs of them when given (:func:`sparselqg.saved.save`; read it back with
        :func:`sparselqg.load_design`, or run an agent from it with
        :meth:`sparselqg.AgentEstimator.from_file`)."""
        return _WRITER[0](path, design=self, strategy=strategy, game=game,
                          observations=observations)


#: The writer of :meth:`EstimatorDesign.save`, :func:`sparselqg.saved.save`, which
#: registers itself when the file format loads (``import sparselqg`` loads it): the
#: file format imports the result types, never the other way round.
_WRITER: list[Callable[..., Any]] = []


def register_writer(write: Callable[..., Any]) -> None:
    """Have :meth:`EstimatorDesign.save` write with ``write(path, design=..., strategy=...,
    game=..., observations=...)`` (:func:`sparselqg.saved.save`)."""
    _WRITER[:] = [write]


#: What :func:`made_for` records: the object each fingerprint is of, and its part.
MADE_FOR = {"game": ("game", "its dynamics or costs"),
            "process_noise": ("game", "its process noise W"),
            "strategy": ("strategy", "its Γ or α"),
            "observations": ("observations", "their C, V or sensor groups"),
            "prior": ("prior covariance", "its numbers")}


def _prior_fingerprint(prior_cov: Any) -> str:
    digest = hashlib.blake2b(digest_size=16)
    hash_array(digest, np.asarray(prior_cov, dtype=float))
    return digest.hexdigest()


def made_for(game: LQGame, strategy: NashStrategy, observations: Observations,
             prior_cov: Any) -> dict:
    """The fingerprints of the objects a design is made from (:data:`MADE_FOR`):
    those of the game, the observations and the strategy are computed once per
    object (:attr:`LQGame.fingerprint`, :attr:`Observations.fingerprint`,
    :func:`~sparselqg.nash.strategy_fingerprint`); the prior's is an (n, n) hash."""
    return {"game": game.fingerprint, "process_noise": game.noise_fingerprint,
            "strategy": strategy_fingerprint(strategy),
            "observations": observations.fingerprint, "prior": _prior_fingerprint(prior_cov)}


def check_made_for(design: Any, who: str, *, game: LQGame | None = None,
                   strategy: NashStrategy | None = None,
                   observations: Observations | None = None, prior_cov: Any = None) -> None:
    """Refuse a design used with a game, strategy, observations or prior other than
    those it was made from (its gains would be another problem's), naming which
    differs. A design without fingerprints (made by hand, or saved before they
    were recorded) is accepted, as is an object not given (None)."""
    recorded = getattr(design, "made_for", None)
    if not recorded:
        return
    if game is not None and observations is not None and observations.horizon is None:
        observations = observations.over(game.horizon)   # as the design read them
    given = {"game": game, "process_noise": game, "strategy": strategy,
             "observations": observations, "prior": prior_cov}
    for key, (noun, part) in MADE_FOR.items():
        obj = given[key]
        if obj is None or recorded.get(key) is None:
            continue
        if _fingerprint_of(key, obj) != recorded[key]:
            differ, one = ("differ", "those") if noun == "observations" else ("differs", "the one")
            raise SparseLQGError(
                f"{who}: the {noun} given {differ} from {one} the design was made for ({part}): "
                f"design again with these, or use the design with its own {noun}")


def _fingerprint_of(key: str, obj: Any) -> str:
    if key == "strategy":
        return strategy_fingerprint(obj)
    if key == "prior":
        return _prior_fingerprint(obj)
    return obj.noise_fingerprint if key == "process_noise" else obj.fingerprint


def stamped(design: EstimatorDesign, game: LQGame, strategy: NashStrategy,
            observations: Observations, prior_cov: Any) -> EstimatorDesign:
    """``design`` with the fingerprints of what it was made from."""
    return dataclasses.replace(design, made_for=made_for(game, strategy, observations,
                                                         prior_cov))


def check_store(store: Sequence[str]) -> None:
    """Refuse a ``store=`` that is not a sequence of names from :data:`STORABLE`."""
    if isinstance(store, str) or not isinstance(store, Sequence | set | frozenset):
        raise SparseLQGError(f"store must be a sequence of names from {STORABLE} "
                             f"(store=() keeps none), got {store!r}")
    unknown = set(store) - set(STORABLE)
    if unknown:
        raise SparseLQGError(f"store may name {STORABLE}, got {sorted(unknown)}")


def _rescaled_norms(norm_post: np.ndarray, S_post: list | None) -> np.ndarray:
    """The posterior Frobenius norms, redone with a scale where the plain sum of
    squares overflowed (entries beyond about 1e154, though the norm is a float)."""
    overflowed = ~np.isfinite(norm_post)
    if not overflowed.any():
        return norm_post
    if S_post is None:
        i, t = (int(k[0]) for k in np.nonzero(overflowed))
        raise NotFiniteError(f"the norm of agent {i}'s posterior covariance at t={t} "
                             "overflows: store 'Sigma_post' to have it computed with a scale")
    for i, t in zip(*np.nonzero(overflowed), strict=True):
        scale = np.abs(S_post[i][t]).max()
        norm_post[i, t] = scale * np.linalg.norm(S_post[i][t] / scale)
    return norm_post


def finish(K: list | None, K_star: list | None, S_prior: list | None, S_post: list | None,
           trace_prior: np.ndarray, trace_post: np.ndarray, norm_post: np.ndarray,
           used: list, lam: list, bound: np.ndarray, stacked_prior: np.ndarray | None,
           stacked_post: np.ndarray | None, r_th: float, method: str,
           provenance: tuple[str, str, int]) -> EstimatorDesign:
    """The design's outputs (the fields of :class:`EstimatorDesign`, in order), read-only,
    with the theorem's verdict per agent and step; ``provenance`` is (engine,
    propagation formulas, problems handed back)."""
    max_lam = np.array([np.max(np.nan_to_num(x, nan=-np.inf), axis=1, initial=0.0)
                        for x in lam])
    guaranteed = max_lam <= bound            # NaN bounds compare False: never guaranteed
    norm_post = _rescaled_norms(norm_post, S_post)
    for series_list in (K, K_star, S_prior, S_post, used, lam):
        for a in series_list or ():
            a.setflags(write=False)
    return EstimatorDesign(K, K_star, S_prior, S_post, trace_prior, trace_post, norm_post,
                           used, lam, bound, guaranteed, stacked_prior, stacked_post,
                           r_th, method, *provenance)
