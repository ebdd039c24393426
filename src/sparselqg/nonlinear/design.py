"""The design about the nominal, as a user asks for it: the linearised designs of
:mod:`sparselqg.nonlinear.estimation`, and by default the iterated one audited by its
own Monte Carlo (:mod:`sparselqg.nonlinear.audit`).

Why the audit is part of the default: the iterated design's covariances hold wherever
the agents' errors stay one-moded (the formation at its noise and at three times it),
but a read that pins a circle, not a point (a range between two robots, where nothing
else reads the bearing), can leave an agent's estimate on the wrong side of the other
robot, every read agreeing, and no covariance describes that. Nothing local to the
design tells such a read from a range–bearing's (docs/nonlinear_estimation.md); its
Monte Carlo does. The audit plays 2,000 rollouts of the design (the step-by-step
engine: 0.6–2 s on the formation, nothing compiled per design) and only
where a design it made is over-confident redesigns without the sensors it blames, with a
warning naming them. A design none of whose sensors is nonlinear over its spread is not
played at all (nothing could be left out): a linear game in nonlinear form still gives
the linear design bit for bit.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Any, Literal

from numpy.typing import ArrayLike

from ..errors import ScenarioWarning, SparseLQGError
from .audit import AUDIT_ROLLOUTS, SensorAudit, audit_design, check_audit_rollouts
from .estimation import LINEARIZED, NonlinearDesign, any_nonlinear, linearized_design
from .game import NonlinearGame
from .ilq import ILQResult
from .sensors import NonlinearObservations

__all__ = ["design_about_nominal", "DESIGNS", "Design", "Linearized"]

#: The designs :func:`design_about_nominal` makes, the default first.
DESIGNS = ("audited", *LINEARIZED)

#: :func:`design_about_nominal`'s ``linearization``.
Design = Literal["audited", "iterated", "statistical", "first_order"]
#: The linearised designs (:data:`~sparselqg.nonlinear.estimation.LINEARIZED`).
Linearized = Literal["iterated", "statistical", "first_order"]


def design_about_nominal(result: ILQResult, sensing: NonlinearObservations,
                         prior_cov: ArrayLike, *, regularization: Any = None,
                         game: NonlinearGame | None = None,
                         linearization: Design = "audited",
                         audit_rollouts: int = AUDIT_ROLLOUTS,
                         **design_estimator_kwargs: Any) -> NonlinearDesign:
    """Design every agent's sparse estimator about ``result``'s nominal.

    Parameters
    ----------
    result : ILQResult
        :func:`~sparselqg.nonlinear.solve_ilq_game`'s answer (a warning where it did
        not converge: its nominal is then no equilibrium).
    sensing : NonlinearObservations
        One list of sensors per player.
    prior_cov : (n, n) array_like
        The covariance of x_0 about the nominal's x̄_0.
    game : NonlinearGame, optional
        The game ``result`` solved, kept as ``nonlinear_game`` for the closed loop
        (its sizes and W must be those of ``result.lq_game``). The audited design
        needs it (its Monte Carlo plays the game).
    linearization : {"audited", "iterated", "statistical", "first_order"}
        ``"audited"`` (the default): the iterated design, played over
        ``audit_rollouts`` rollouts (seed 0) and, where that finds it may be
        over-confident of an agent, made again without the nonlinear sensors that cause it
        (:func:`~sparselqg.nonlinear.audit.audit_design`; a :class:`ScenarioWarning`
        names each one left out, and ``left_out`` holds them). Without ``game`` it is
        the iterated design, with a warning where a sensor is nonlinear. The others
        are :func:`~sparselqg.nonlinear.estimation.linearized_design`'s: the
        statistical design's decisions with refitted gains and an iterated update
        online, the sensors linearised statistically over the agents' spreads, or
        their Jacobians at the nominal.
    audit_rollouts : int
        The audit's rollouts for each design it plays.
    regularization, **design_estimator_kwargs
        Passed to :func:`sparselqg.design_estimator` (``r_th``, ``solver``,
        ``engine``, ``penalty``, ``propagation``, ``store``, ``sensor_costs``, ...).
    """
    def design_at(kept: NonlinearObservations, how: Linearized = "iterated") -> NonlinearDesign:
        return linearized_design(result, kept, prior_cov, regularization=regularization,
                                 game=game, linearization=how, **design_estimator_kwargs)

    if linearization not in DESIGNS:
        raise SparseLQGError(f"linearization must be one of {list(DESIGNS)}, got "
                             f"{linearization!r}")
    if linearization != "audited":
        return design_at(sensing, linearization)
    check_audit_rollouts(audit_rollouts, "design_about_nominal: audit_rollouts")
    first = design_at(sensing)
    if not any_nonlinear(first.observations, first.sensing):
        return replace(first, linearization="audited")
    if game is None:
        warnings.warn("design_about_nominal: the audited design plays the game, and no game= "
                      "was given: this is the iterated design, its covariances unchecked "
                      "(pass game= to audit it)", ScenarioWarning, stacklevel=2)
        return first

    def quietly(kept: NonlinearObservations) -> NonlinearDesign:
        with warnings.catch_warnings():
            # the first design said what there is to say about the game and the penalty
            warnings.simplefilter("ignore", ScenarioWarning)
            return design_at(kept)
    audit = audit_design(first, quietly, audit_rollouts, seed=0)
    if audit.left_out:
        warnings.warn(_left_out_message(audit), ScenarioWarning, stacklevel=2)
    return replace(audit.design, linearization="audited", left_out=audit.left_out)


def _left_out_message(audit: SensorAudit) -> str:
    first, chosen = audit.trials[0], audit.chosen
    names = ", ".join(f"agent {i}'s {name!r}" for i, name in audit.left_out)
    return (f"design_about_nominal: the audit left out {names}: with them the design's "
            f"Monte Carlo ({len(audit.trials)} designs of {audit.consistency.n_rollouts} "
            f"rollouts each) found up to {first.outlying.max():.1%} of an agent's rollouts "
            f"outlying, errors that no covariance describes; without them "
            f"{chosen.outlying.max():.1%}. The design's left_out lists them; "
            "linearization='iterated' keeps every sensor")
