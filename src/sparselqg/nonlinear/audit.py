"""Which sensors no Gaussian design describes, found by the design's own Monte Carlo.

A design about the nominal predicts each agent's error covariance, and its closed
loop's Monte Carlo checks it (:func:`~sparselqg.nonlinear.closed_loop.consistency`).
Where a sensor's reads make an agent's errors multi-modal, no covariance describes
them, whatever linearisation the design uses. Two robots that range to each other are
the plain case: a range pins a circle, so an agent whose estimate of the other robot
starts a few spreads to one side watches it pass on the wrong side of itself at the
closest approach, every range read agreeing (86 of 100 outlying rollouts of the
range-only robots in the tests are such). A Gaussian filter keeps one mode; the read
that would tell the sides apart never comes.

:func:`audit_sensors` finds such sensors the way a user would: it leaves out, one at a
time, each nonlinear sensor of an agent whose errors the design does not describe, redesigns
without it (the group lasso then reads the others), plays the same rollouts (common
random numbers, so the comparison is not the noise's), and keeps the leaving-out that
leaves the fewest agents over-confident, then the fewest rollouts outlying; it repeats
until every agent's check holds or no leaving-out helps. Every design it tried is in the answer,
with its consistency and costs, so the price of honesty is plain.

The check is on over-confidence only (:attr:`AuditTrial.honest`): an agent fails where
its share of outlying rollouts may be above :data:`HONEST_OUTLYING` (the one-sided
:data:`AUDIT_CONFIDENCE` upper confidence bound of the share, Clopper–Pearson's, is
above it: a margin for the audit's own sampling error, so that a design it passes meets
the target on other rollouts), or its average NEES is above the tolerance (1.25 n) at
more than :data:`HONEST_ABOVE` of its steps. A design
that is a little conservative (its average NEES under 0.8 n at some steps, as the
formation's at three times its noise) misleads no one who sizes a budget by it, and
leaving out a sensor would not cure it. The Monte Carlo is the step-by-step engine's
(:func:`~sparselqg.nonlinear.closed_loop.monte_carlo` with ``engine="numpy"``): the
fused engine compiles one program per design, seconds each, where the audit plays
:data:`AUDIT_ROLLOUTS` rollouts of several designs; both give the same numbers to
round-off.

:func:`sparselqg.nonlinear.design_about_nominal` audits its default design this way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import SparseLQGError
from ..simulate.play import check_count
from .closed_loop import NEES_TOLERANCE, Consistency, consistency, monte_carlo
from .estimation import NonlinearDesign, nonlinear_sensors
from .sensors import NonlinearObservations

__all__ = ["audit_sensors", "audit_design", "SensorAudit", "AuditTrial", "without",
           "check_audit_rollouts",
           "HONEST_OUTLYING", "AUDIT_CONFIDENCE", "HONEST_ABOVE", "AUDIT_ROLLOUTS",
           "outlying_bound"]

#: The largest share of an agent's rollouts that may be outlying (NEES beyond the χ²_n
#: quantile :data:`~sparselqg.nonlinear.closed_loop.OUTLYING_PROBABILITY` at some step)
#: in an honest design.
HONEST_OUTLYING = 0.01

#: The confidence with which the audit holds an agent's outlying share to
#: :data:`HONEST_OUTLYING`. At :data:`AUDIT_ROLLOUTS` rollouts it passes at most 9
#: outlying of 2,000: a design whose rate is 0.9 % passes 1.5 times in 100 and one whose
#: rate is 0.25 % (the formation's largest) fails 3 times in 100. A plain 1 % check of
#: 400 rollouts passed a design whose rate is 1.5 % 28 times in 100.
AUDIT_CONFIDENCE = 0.99

#: The largest fraction of an agent's steps whose average NEES lies above the upper end
#: of :data:`~sparselqg.nonlinear.closed_loop.NEES_TOLERANCE` times n in an honest design
#: (the issue's consistency target asks 90 % of the steps within the tolerance).
HONEST_ABOVE = 0.1

#: The rollouts an audit plays for each design (step by step: about 0.9 s on the
#: formation, T = 60, n = 12).
AUDIT_ROLLOUTS = 2000


def outlying_bound(share: ArrayLike, rollouts: int,
                   confidence: float = AUDIT_CONFIDENCE) -> NDArray[np.float64]:
    """The one-sided upper confidence bound (Clopper–Pearson) of a rate of which
    ``share`` of ``rollouts`` draws were seen."""
    from scipy.stats import beta
    seen = np.rint(np.asarray(share, dtype=float) * rollouts)
    return np.where(seen >= rollouts, 1.0,
                    beta.ppf(confidence, seen + 1, np.maximum(rollouts - seen, 1)))


@dataclass(frozen=True)
class AuditTrial:
    """One design :func:`audit_sensors` played.

    Attributes
    ----------
    left_out : tuple of (int, str)
        The (agent, sensor name) pairs left out of this design, in the order chosen.
    outlying, within, above : (N,) ndarray
        Each agent's share of outlying rollouts, and the fractions of its steps whose
        average NEES is within the tolerance and above it.
    mean_cost : (N,) ndarray
        Each player's mean cost over the rollouts.
    rollouts : int
        The rollouts played.
    usage : float
        The design's overall sensor usage.
    """

    left_out: tuple[tuple[int, str], ...]
    outlying: NDArray[np.float64]
    within: NDArray[np.float64]
    above: NDArray[np.float64]
    mean_cost: NDArray[np.float64]
    usage: float
    rollouts: int

    @property
    def honest(self) -> bool:
        """No agent over-confident: its outlying share's upper confidence bound
        (:func:`outlying_bound`) at most :data:`HONEST_OUTLYING` and at most
        :data:`HONEST_ABOVE` of its steps above the tolerance."""
        return not _failing(self)


@dataclass(frozen=True, eq=False)
class SensorAudit:
    """What :func:`audit_sensors` returns.

    Attributes
    ----------
    design : NonlinearDesign
        The last design accepted (the first one, where nothing was left out).
    sensing : NonlinearObservations
        Its sensors.
    chosen : AuditTrial
        Its trial (what it left out, its consistency and costs).
    consistency : Consistency
        ``design``'s check on the audit's rollouts.
    trials : tuple of AuditTrial
        Every design played, the first one (nothing left out) first.
    """

    design: NonlinearDesign
    sensing: NonlinearObservations
    chosen: AuditTrial
    consistency: Consistency
    trials: tuple[AuditTrial, ...]

    @property
    def left_out(self) -> tuple[tuple[int, str], ...]:
        """The (agent, sensor name) pairs left out, in the order chosen."""
        return self.chosen.left_out

    @property
    def honest(self) -> bool:
        """Whether ``design``'s check holds (:attr:`AuditTrial.honest`)."""
        return self.chosen.honest

    def __repr__(self) -> str:
        dropped = ", ".join(f"agent {i} {name!r}" for i, name in self.left_out) or "nothing"
        return (f"SensorAudit(left out: {dropped}; honest: {self.honest}; "
                f"{len(self.trials)} designs played)")


def check_audit_rollouts(rollouts: int, what: str) -> int:
    """``rollouts`` (named ``what`` in the error) if an audit of so many can pass a
    design: the bound on a share of none of them outlying below :data:`HONEST_OUTLYING`."""
    rollouts = check_count(what, rollouts)
    if outlying_bound(0.0, rollouts) > HONEST_OUTLYING:
        fewest = int(np.ceil(np.log(1 - AUDIT_CONFIDENCE) / np.log(1 - HONEST_OUTLYING)))
        raise SparseLQGError(f"{what} must be at least {fewest}, so that a design none of "
                             f"whose rollouts is outlying can pass (the "
                             f"{AUDIT_CONFIDENCE:.0%} bound on a share of 0 of them is then "
                             f"below {HONEST_OUTLYING:.0%}), got {rollouts}")
    return rollouts


def audit_sensors(design_at: Callable[[NonlinearObservations], NonlinearDesign],
                  sensing: NonlinearObservations, rollouts: int = AUDIT_ROLLOUTS,
                  seed: int = 0) -> SensorAudit:
    """Leave out the sensors whose reads no Gaussian design describes (module docstring).

    Parameters
    ----------
    design_at : callable ``(sensing) -> NonlinearDesign``
        Designs about the nominal with the sensors given, e.g. ``lambda s:
        design_about_nominal(result, s, P0, game=game, regularization=reg,
        linearization="iterated")`` (the game is needed for the Monte Carlo).
    sensing : NonlinearObservations
        Every agent's sensors; an agent keeps at least one.
    rollouts : int
        The rollouts of each design's Monte Carlo (:data:`AUDIT_ROLLOUTS`); every
        design plays the same ones (``seed``).
    seed : int
        The rollouts' seed (an integer, so that every design plays the same ones).

    Returns
    -------
    SensorAudit
        Check its choice on other rollouts (another seed) before trusting it: the
        audit chose on these.
    """
    if not isinstance(sensing, NonlinearObservations):
        raise SparseLQGError("audit_sensors needs a NonlinearObservations, got "
                             f"{type(sensing).__name__}")
    return audit_design(_designed(design_at, sensing), design_at, rollouts, seed)


def audit_design(first: NonlinearDesign,
                 design_at: Callable[[NonlinearObservations], NonlinearDesign],
                 rollouts: int = AUDIT_ROLLOUTS, seed: int = 0) -> SensorAudit:
    """:func:`audit_sensors` from a design already made, ``first`` (``design_at`` of its
    sensors), which the audit does not make again."""
    rollouts = check_audit_rollouts(rollouts, "audit_sensors: rollouts")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        # a Generator would give every design other rollouts: no common random numbers
        raise SparseLQGError(f"audit_sensors: seed must be an integer (every design plays "
                             f"the same rollouts), got {type(seed).__name__}")

    def play(design: NonlinearDesign, left_out: tuple[tuple[int, str], ...]
             ) -> tuple[AuditTrial, NonlinearDesign, Consistency]:
        mc = monte_carlo(design, rollouts, seed, engine="numpy")
        check = consistency(design, mc)
        nees = check.nees / check.dof
        trial = AuditTrial(left_out, check.outlying, check.within,
                           (nees > NEES_TOLERANCE[1]).mean(axis=1), mc.mean_cost,
                           design.design.overall_usage(), rollouts)
        return trial, design, check

    best, design, check = play(first, ())
    trials, kept = [best], first.sensing
    while not best.honest:
        tried = [play(_designed(design_at, without(kept, i, name)), (*best.left_out, (i, name)))
                 for i in _failing(best) for name in _nonlinear_names(design, i)
                 if len(kept.names[i]) > 1]
        trials += [t for t, _, _ in tried]
        better = [candidate for candidate in tried if _rank(candidate[0]) < _rank(best)]
        if not better:
            break
        best, design, check = min(better, key=lambda c: _rank(c[0]))
        kept = design.sensing
    return SensorAudit(design, kept, best, check, tuple(trials))


def _designed(design_at: Callable[[NonlinearObservations], NonlinearDesign],
              sensing: NonlinearObservations) -> NonlinearDesign:
    design = design_at(sensing)
    if not isinstance(design, NonlinearDesign):
        raise SparseLQGError("audit_sensors: design_at must return a NonlinearDesign "
                             f"(design_about_nominal's), got {type(design).__name__}")
    return design


def _nonlinear_names(design: NonlinearDesign, agent: int) -> list[str]:
    """The names of agent ``agent``'s sensors that ``design`` found nonlinear over its
    spread (:func:`~sparselqg.nonlinear.estimation.nonlinear_sensors`)."""
    found = nonlinear_sensors(design.observations, design.sensing, agent)
    return [name for name, nonlinear in zip(design.sensing.names[agent], found, strict=True)
            if nonlinear]


def without(sensing: NonlinearObservations, agent: int, name: str) -> NonlinearObservations:
    """``sensing`` with agent ``agent``'s sensor ``name`` left out."""
    return NonlinearObservations([[s for s in own if not (i == agent and s.name == name)]
                                  for i, own in enumerate(sensing.sensors)])


def _failing(trial: AuditTrial) -> list[int]:
    """The agents that the design is over-confident of (:attr:`AuditTrial.honest`)."""
    bound = outlying_bound(trial.outlying, trial.rollouts)
    return [i for i in range(trial.outlying.size)
            if bound[i] > HONEST_OUTLYING or trial.above[i] > HONEST_ABOVE]


def _rank(trial: AuditTrial) -> tuple[int, float, float]:
    """Smaller is more honest: the agents over-confident, then the outlying shares and
    the fractions of steps above the tolerance, summed over the agents (where two agents
    fail alike, leaving out one's sensor helps that one only, which the worst agent's
    share alone would not see)."""
    return len(_failing(trial)), float(trial.outlying.sum()), float(trial.above.sum())
