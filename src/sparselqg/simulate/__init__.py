"""Batched Monte Carlo play of the LQG game with distributed estimation (Algorithm 1).

Code time runs t = 0..T (the paper's t = 1..T+1). At every step t = 0..T-1
(convention 16) each agent i

1. measures :math:`y^i_t = C^i_t x_t + v^i_t`, :math:`v^i_t \\sim \\mathcal N(0, V^i_t)`,
   independent across agents (eq. ind_obs, convention 3);
2. updates its estimate with its gain (eq. post_x_update),
   :math:`\\hat x^i_t = \\hat x^{i-}_t + K^i_t (y^i_t - C^i_t \\hat x^{i-}_t)`;
3. estimates the joint control :math:`\\hat u^i_t = -\\Gamma_t \\hat x^i_t - \\alpha_t`
   (eq. estimated_control) and applies its own block,
   :math:`u_t = \\sum_j E^j \\hat u^j_t` (eq. actual_control);
4. predicts :math:`\\hat x^{i-}_{t+1} = A_t \\hat x^i_t + B_t \\hat u^i_t + d_t` with its
   *own* estimate of the joint control (eq. prior_x_update, with the game's drift
   :math:`d_t`, zero unless given),

while the state moves by :math:`x_{t+1} = A_t x_t + B_t u_t + d_t + w_t`, with the same
:math:`w_t \\sim \\mathcal N(0, W_t)` for everyone (eq. lqgg_dyn, convention 1). At t = T
the agents measure and update once more, with no control. Initially
:math:`x_0 \\sim \\mathcal N(\\bar x, \\Sigma^-_{x})` and every agent's prior estimate is
:math:`\\bar x` (convention 2). No agent reads another's observations or estimates.

:func:`simulate` plays many rollouts at once; :func:`expected_cost` gives the
exact expected cost of the same play from the propagated first two moments.

The package, one job a module:

* :mod:`.play`: the play's inputs, validated once (``Play``, ``validate_play``);
* :mod:`.streams`: the random streams and their standard normals, shared with
  the nonlinear closed loop;
* :mod:`.step_maps`: every step's matrices, the agents' filter
  (:func:`sparselqg.online.filter_step`) folded for batches of rollouts;
* :mod:`.montecarlo`: :func:`simulate`, chunks of rollouts in threads;
* :mod:`.rollouts`: the result, :class:`Rollouts`, and its statistics;
* :mod:`.moments`: :func:`expected_cost`, exact, from the propagated moments.
"""

from __future__ import annotations

from .moments import expected_cost
from .montecarlo import DEFAULT_CHUNK_SIZE, simulate
from .rollouts import KEEPABLE, Rollouts  # noqa: F401  KEEPABLE: sparselqg.simulate's name
from .streams import STREAM_BLOCK

__all__ = ["Rollouts", "simulate", "expected_cost", "STREAM_BLOCK", "DEFAULT_CHUNK_SIZE"]
