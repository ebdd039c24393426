"""The options of the iterative LQ games (:func:`sparselqg.nonlinear.solve_ilq_game`):
one documented dataclass, each field also a keyword of the solve, checked in one place."""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..errors import SparseLQGError
from ._arguments import check_count, check_flag, check_number

__all__ = ["ILQOptions", "checked_options"]


@dataclass(frozen=True)
class ILQOptions:
    """The options of :func:`solve_ilq_game` (each also a keyword of it).

    Attributes
    ----------
    max_iterations : int
        The most LQ games solved.
    tolerance : float
        Converged when the undamped LQ step's largest feedforward, ``max_t |α_t|_∞``,
        is at most this.
    trust_region : float
        The most any state component of a new nominal may differ from the current
        one (the step ε is halved until it does, at most ``max_halvings`` times).
    max_halvings : int
    regularization : float
        Added to each player's own control Hessian where the iteration regularises.
    damping : float or None
        The proximal damping μ added to each player's state Hessians and own control
        Hessian (as ilqgames' state and control regularisation). None: chosen per
        iteration (:func:`_next_damping`: raised after a failed step, lowered after a
        successful one, off near the answer) and the solve ends at an undamped fixed
        point. Given: held in every iteration; the fixed point is then the damped LQ
        games' (``undamped_residual`` says how far it is from an undamped one:
        damping changes Γ, and through Γ the feedback equilibrium, docs/nonlinear.md).
    time_budget : float or None
        Seconds after which no further iteration starts (an anytime solve, as
        ilqgames' receding horizon: the result is then not converged).
    stop_state_change : float or None
        Also stop, converged, once a step moves no state component of the nominal by
        more than this (ilqgames' rule, 0.1 in its examples: a loose one, the
        result's max|α| is then above ``tolerance``; ``reason`` says which rule
        stopped it). None: only ``tolerance`` decides.
    second_order : bool
        Add the dynamics' second-order (DDP) term to each player's Hessians in every
        iteration after the first (the last iterations then converge quadratically);
        False: the Gauss-Newton iteration of ilqgames, cheaper an iteration.
    """

    max_iterations: int = 100
    tolerance: float = 1e-6
    trust_region: float = 5.0
    max_halvings: int = 20
    regularization: float = 1e-6
    damping: float | None = None
    time_budget: float | None = None
    stop_state_change: float | None = None
    second_order: bool = True


def checked_options(options: ILQOptions | None, keywords: dict) -> ILQOptions:
    """``options`` with ``keywords`` over it, each checked (the message names it)."""
    where = "solve_ilq_game"
    if options is None:
        options = ILQOptions()
    elif not isinstance(options, ILQOptions):
        raise SparseLQGError(f"{where}: options must be an ILQOptions, got "
                             f"{type(options).__name__}")
    unknown = sorted(set(keywords) - set(ILQOptions.__dataclass_fields__))
    if unknown:
        raise SparseLQGError(f"{where}: unknown option {unknown[0]!r} (the options: "
                             f"{', '.join(ILQOptions.__dataclass_fields__)})")
    options = replace(options, **keywords)
    for name in ("tolerance", "trust_region"):
        check_number(where, name, getattr(options, name))
    check_number(where, "regularization", options.regularization, positive=False)
    if options.damping is not None:
        check_number(where, "damping", options.damping, positive=False)
    check_count(where, "max_iterations", options.max_iterations)
    check_count(where, "max_halvings", options.max_halvings)
    for name in ("time_budget", "stop_state_change"):
        if getattr(options, name) is not None:
            check_number(where, name, getattr(options, name))
    check_flag(where, "second_order", options.second_order)
    return options
