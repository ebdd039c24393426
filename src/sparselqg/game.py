"""The N-player finite-horizon LQ game with process noise (paper, Section II-A).

Player i minimises

.. math::

    \\sum_{t=0}^{T-1} \\tfrac12\\,\\mathbb E\\big[x_t^\\top Q^i_t x_t + 2 x_t^\\top S^i_t u_t
    + u_t^\\top R^i_t u_t + 2 q^{i\\top}_t x_t + 2 r^{i\\top}_t u_t\\big] + c^i_t
    + \\tfrac12\\,\\mathbb E\\big[x_T^\\top Q^i_T x_T + 2 q^{i\\top}_T x_T\\big] + c^i_T

subject to :math:`x_{t+1} = A_t x_t + B_t u_t + d_t + w_t`, :math:`w_t \\sim \\mathcal N(0, W_t)`.
The optional constants :math:`c^i_t` do not change any strategy; they let a
scenario report costs exactly as a paper prints them (conventions 6, 17). The
cross weights :math:`S^i_t` and the drift :math:`d_t` are zero unless given.

:math:`Q^i` may be indefinite (zero-sum and pursuit-evasion games): what a
player's problem needs is its second-order condition at every step, checked by
the Nash recursion (docs/games.md, decision 52).

The paper assumes block-diagonal :math:`A_t, B_t` over players; nothing in the
Nash solver or in the error propagation needs it, so sparselqg accepts coupled
dynamics too (docs/decisions.md).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._checks import (
    as_float_array,
    check_covariance,
    check_definite,
    check_dims,
    check_fits_in_memory,
    check_horizon,
    check_per_agent,
    check_shape,
    check_symmetric,
    offsets,
    time_series,
)
from .errors import DimensionError
from .numerics import hash_array

__all__ = ["LQGame", "game_bytes_per_step"]


def _infer_horizon(A: np.ndarray, B: np.ndarray,
                   horizon: int | None) -> tuple[int, str | None]:
    """T and what set it: ``None`` for ``horizon=``, else the name of A or B (whose
    number of steps it is, for the messages of :func:`_per_step`)."""
    candidates = {}
    for name, arr in (("A", A), ("B", B)):
        if arr.ndim == 3:
            candidates[name] = arr.shape[0]
    if horizon is not None:
        candidates["horizon"] = check_horizon("horizon", horizon)
    values = set(candidates.values())
    if len(values) > 1:
        raise DimensionError(f"the horizons disagree: {candidates}")
    if not values:
        raise DimensionError("A and B are constant: pass horizon= to fix the number of steps")
    T = values.pop()
    if T < 1:
        raise DimensionError("the horizon is empty: A or B has 0 time steps")
    source = None if horizon is not None else next(iter(candidates))
    return T, source


def game_bytes_per_step(n_players: int, n: int, m: int) -> int:
    """The memory one step of a game's stored arrays takes: each player's Q, q,
    R, r and c, and W (A and B, when constant, are one matrix seen T times)."""
    return 8 * (n_players * (n * n + n + 1 + m * m + m) + n * n)


def _per_step(name: str, value: ArrayLike, length: int, inner_shape: tuple[int, ...],
              source: str | None = None, T: int | None = None) -> np.ndarray:
    """``time_series`` followed by the exact shape check; a time series of the wrong
    length is refused, never read as another horizon, and where the horizon came
    from A's or B's length (``source``) the message says so."""
    arr = as_float_array(name, value)
    if source is not None and arr.ndim == len(inner_shape) + 1 and arr.shape[0] != length:
        rule = "T" if length == T else "T+1"
        raise DimensionError(
            f"{name} has {arr.shape[0]} time steps, expected {length}: the horizon T={T} "
            f"is {source}'s number of steps, so {name} needs {rule} (pass horizon= if "
            f"{source} is the one of the wrong length)")
    arr = time_series(name, arr, length, len(inner_shape))
    check_shape(name, arr, (length, *inner_shape))
    return arr


def _cross_weights(S: ArrayLike | None, N: int, T: int, n: int, m: int,
                   steps: dict[str, Any]) -> np.ndarray:
    """The players' (N, T, n, m) cross weights; zero (a view, no memory) if omitted."""
    if S is None:
        return np.broadcast_to(np.zeros(()), (N, T, n, m))
    Ss = check_per_agent("S", S, N, "player")
    return np.stack([_per_step(f"S[{i}]", Ss[i], T, (n, m), **steps) for i in range(N)])


def _is_state_space(value: object) -> bool:
    """Whether ``value`` looks like a state-space model (python-control's
    ``StateSpace``, scipy.signal's ``dlti``): matrices ``A`` and ``B`` and a time
    base ``dt``, read by duck typing so that neither library is imported."""
    return all(hasattr(value, name) for name in ("A", "B", "dt"))


def _discrete_dynamics(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """The (A, B) of a discrete-time state-space ``model``; one line naming what is
    wrong otherwise (not a model, continuous time, an unspecified time base)."""
    kind = type(model).__name__
    if not _is_state_space(model):
        raise DimensionError(f"model must be a state-space model with attributes A, B and dt "
                             f"(python-control's StateSpace, scipy.signal's dlti), got {kind}")
    dt = model.dt
    if dt is None or (dt is not True and not dt):
        raise DimensionError(
            f"model ({kind}) is not discrete-time (dt={dt!r}): the game steps "
            "x_{t+1} = A x_t + B u_t, so sample it first (python-control: "
            "control.sample_system(model, Ts); scipy: model.to_discrete(Ts))")
    return as_float_array("model.A", model.A), as_float_array("model.B", model.B)


class LQGame:
    """An N-player LQ game; validated and broadcast over time once, at construction.

    Every time series has exactly its number of steps: one of another length is
    refused with its name and both lengths.

    Parameters
    ----------
    A : (n, n) or (T, n, n) array_like
    B : (n, m) or (T, n, m) array_like
    Q : sequence of N arrays, each (n, n) or (T+1, n, n)
        Player i's state weight, the last step being the terminal weight;
        symmetric, possibly indefinite (the Nash recursion checks each player's
        second-order condition).
    q : sequence of N arrays, each (n,) or (T+1, n)
    R : sequence of N arrays, each (m, m) or (T, m, m)
        Player i's weight on the *joint* control; cross blocks allowed, the own
        block :math:`R^i_{ii}` must be positive definite.
    r : sequence of N arrays, each (m,) or (T, m)
    W : (n, n) or (T, n, n) array_like, optional
        Process-noise covariance (zero if omitted).
    state_dims, control_dims : sequence of int
        Sizes of each player's slice of the joint state and control.
    c : sequence of N arrays, each scalar or (T+1,), optional
        Constant cost per step (does not affect strategies).
    horizon : int, optional
        Needed only when A and B are both constant.
    S : sequence of N arrays, each (n, m) or (T, n, m), optional
        Player i's state-control cross weight, :math:`x_t^\\top S^i_t u_t` in the
        stage cost (with the ½ of every quadratic term: ½·2xᵀSu); zero if omitted.
    drift : (n,) or (T, n) array_like, optional
        The affine drift :math:`d_t` of the dynamics (zero if omitted).

    Attributes
    ----------
    A : (T, n, n) ndarray
    B : (T, n, m) ndarray
    W : (T, n, n) ndarray
    d : (T, n) ndarray
        The drift (zeros if none was given).
    Q : (N, T+1, n, n) ndarray
    q : (N, T+1, n) ndarray
    R : (N, T, m, m) ndarray
    S : (N, T, n, m) ndarray
    r : (N, T, m) ndarray
    c : (N, T+1) ndarray
    state_slices, control_slices : list of slice
        Each player's slice of the joint state and of the joint control.

    Examples
    --------
    Two carts on a line, ``x = [p1, v1, p2, v2]``, both paying ½(p1 - p2)² and each
    its own force; constant matrices are broadcast over the horizon:

    >>> import numpy as np
    >>> import sparselqg as sl
    >>> dt = 0.1
    >>> A = np.kron(np.eye(2), [[1.0, dt], [0.0, 1.0]])
    >>> B = np.kron(np.eye(2), [[dt**2 / 2], [dt]])
    >>> D = np.array([[1.0, 0.0, -1.0, 0.0]])
    >>> game = sl.LQGame(A, B, Q=[D.T @ D, D.T @ D], q=[np.zeros(4)] * 2,
    ...                  R=[np.diag([1.0, 0.0]), np.diag([0.0, 1.0])], r=[np.zeros(2)] * 2,
    ...                  state_dims=[2, 2], control_dims=[1, 1], horizon=20)
    >>> game
    LQGame(N=2, T=20, n=4, m=2)
    >>> game.A.shape, game.Q.shape, game.R.shape
    ((20, 4, 4), (2, 21, 4, 4), (2, 20, 2, 2))
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    W: NDArray[np.float64]
    d: NDArray[np.float64]
    Q: NDArray[np.float64]
    q: NDArray[np.float64]
    R: NDArray[np.float64]
    S: NDArray[np.float64]
    r: NDArray[np.float64]
    c: NDArray[np.float64]
    state_dims: tuple[int, ...]
    control_dims: tuple[int, ...]
    state_slices: list[slice]
    control_slices: list[slice]
    _fingerprint: str | None             # computed on first use (the arrays are read-only)
    _noise_fingerprint: str | None

    @np.errstate(all="ignore")      # a refused input gives its one message, no numpy warning
    def __init__(self, A: ArrayLike, B: ArrayLike, Q: ArrayLike, q: ArrayLike, R: ArrayLike,
                 r: ArrayLike, W: ArrayLike | None = None, *, state_dims: Sequence[int],
                 control_dims: Sequence[int], c: ArrayLike | None = None,
                 horizon: int | None = None, S: ArrayLike | None = None,
                 drift: ArrayLike | None = None) -> None:
        if _is_state_space(A):
            raise DimensionError(f"A is a state-space model ({type(A).__name__}), not an "
                                 "array: build the game with LQGame.from_statespace(model, ...)")
        A, B = as_float_array("A", A), as_float_array("B", B)
        T, source = _infer_horizon(A, B, horizon)
        A = time_series("A", A, T, 2)
        B = time_series("B", B, T, 2)
        n = A.shape[1]
        check_shape("A", A, (T, n, n))
        if B.shape[1] != n:
            raise DimensionError(f"B has shape {B.shape[1:]} per step, expected ({n}, m)")
        m = B.shape[2]
        state_dims = check_dims("state_dims", state_dims, n, "the state dimension n")
        control_dims = check_dims("control_dims", control_dims, m, "the control dimension m")
        N = len(state_dims)
        if len(control_dims) != N:
            raise DimensionError(
                f"state_dims names {N} players but control_dims names {len(control_dims)}"
            )
        check_fits_in_memory("the game's cost and noise arrays", T + 1,
                             game_bytes_per_step(N, n, m))
        Qs = check_per_agent("Q", Q, N, "player")
        qs = check_per_agent("q", q, N, "player")
        Rs = check_per_agent("R", R, N, "player")
        rs = check_per_agent("r", r, N, "player")
        # each player's shape is checked before stacking, so that a wrong size is
        # reported by name, not as numpy's "all input arrays must have the same shape"
        # (checked before stacking, while a constant is still one matrix seen T+1 times)
        steps: dict[str, Any] = {"source": source, "T": T}
        Q = [_per_step(f"Q[{i}]", Qs[i], T + 1, (n, n), **steps) for i in range(N)]
        q = np.stack([_per_step(f"q[{i}]", qs[i], T + 1, (n,), **steps) for i in range(N)])
        R = [_per_step(f"R[{i}]", Rs[i], T, (m, m), **steps) for i in range(N)]
        r = np.stack([_per_step(f"r[{i}]", rs[i], T, (m,), **steps) for i in range(N)])
        S = _cross_weights(S, N, T, n, m, steps)
        d = (np.broadcast_to(np.zeros(()), (T, n)) if drift is None
             else _per_step("drift", drift, T, (n,), **steps))
        cu = offsets(control_dims)
        for i in range(N):
            # Q may be indefinite: the second-order conditions are the Nash recursion's
            check_symmetric(f"Q[{i}]", Q[i])
            check_symmetric(f"R[{i}]", R[i])
            own = R[i][:, cu[i], cu[i]]
            check_definite(f"R[{i}] own block (player {i}'s control cost)", own, strict=True)
        Q, R = np.stack(Q), np.stack(R)
        if W is None:
            W = np.zeros((T, n, n))
        else:
            W = _per_step("W", W, T, (n, n), **steps)
            check_covariance("W", W, strict=False)
        if c is None:
            c = np.zeros((N, T + 1))
        else:
            cs = check_per_agent("c", c, N, "player")
            c = np.stack([_per_step(f"c[{i}]", cs[i], T + 1, (), **steps) for i in range(N)])
        self.A, self.B, self.W, self.d = A, B, W, d
        self.Q, self.q, self.R, self.r, self.c, self.S = Q, q, R, r, c, S
        self.state_dims, self.control_dims = state_dims, control_dims
        self.state_slices = offsets(state_dims)
        self.control_slices = cu
        for arr in (A, B, W, d, Q, q, R, r, c, S):
            arr.setflags(write=False)
        self._fingerprint = self._noise_fingerprint = None

    @classmethod
    def from_statespace(cls, model: object, Q: ArrayLike, q: ArrayLike, R: ArrayLike,
                        r: ArrayLike, W: ArrayLike | None = None, *, state_dims: Sequence[int],
                        control_dims: Sequence[int], horizon: int,
                        **options: ArrayLike | None) -> LQGame:
        """The game whose dynamics are a discrete-time state-space model's,
        :math:`x_{t+1} = A x_t + B u_t`, constant over ``horizon`` steps.

        Parameters
        ----------
        model : state-space model
            Anything with matrices ``A`` (n, n), ``B`` (n, m) and a discrete time
            base ``dt`` (python-control's ``StateSpace``, scipy.signal's ``dlti``;
            read by duck typing, neither library is needed). Its output matrices C
            and D are not used: each agent's sensors are its
            :class:`~sparselqg.Observations`.
        Q, q, R, r, W, state_dims, control_dims
            As for :class:`LQGame`.
        horizon : int
            T, the number of control steps.
        **options
            ``c``, ``S``, ``drift``: as for :class:`LQGame`.

        Returns
        -------
        LQGame

        Raises
        ------
        DimensionError
            ``model`` is not a state-space model, or not discrete-time (sample a
            continuous model first, e.g. with ``control.sample_system``).

        Examples
        --------
        A cart sampled at 10 Hz, as scipy.signal writes it (python-control's
        ``control.ss(A, B, C, D, dt=0.1)`` is taken the same way):

        >>> import numpy as np
        >>> import scipy.signal
        >>> import sparselqg as sl
        >>> cart = scipy.signal.StateSpace([[1, 0.1], [0, 1]], [[0.005], [0.1]],
        ...                                [[1, 0]], [[0]], dt=0.1)
        >>> sl.LQGame.from_statespace(cart, Q=[np.eye(2)], q=[np.zeros(2)], R=[np.eye(1)],
        ...                           r=[np.zeros(1)], state_dims=[2], control_dims=[1],
        ...                           horizon=50)
        LQGame(N=1, T=50, n=2, m=1)
        """
        A, B = _discrete_dynamics(model)
        return cls(A, B, Q, q, R, r, W, state_dims=state_dims, control_dims=control_dims,
                   horizon=horizon, **options)

    @property
    def fingerprint(self) -> str:
        """A hash of everything that decides the Nash strategy (A, B, d, Q, q, R, S, r
        and the players' slices; not W or c, which change only its constants), so
        that a strategy can be checked against the game it is used with."""
        if self._fingerprint is None:
            digest = hashlib.blake2b(digest_size=16)
            digest.update(repr((self.state_dims, self.control_dims)).encode())
            for arr in (self.A, self.B, self.d, self.Q, self.q, self.R, self.S, self.r):
                hash_array(digest, arr)
            self._fingerprint = digest.hexdigest()
        return self._fingerprint

    @property
    def noise_fingerprint(self) -> str:
        """A hash of the process noise W, which :attr:`fingerprint` leaves out but an
        estimator design depends on (computed once: the game is immutable)."""
        if self._noise_fingerprint is None:
            digest = hashlib.blake2b(digest_size=16)
            hash_array(digest, self.W)
            self._noise_fingerprint = digest.hexdigest()
        return self._noise_fingerprint

    @property
    def horizon(self) -> int:
        """T, the number of control steps."""
        return self.A.shape[0]

    @property
    def n_players(self) -> int:
        return len(self.state_dims)

    @property
    def n_states(self) -> int:
        return self.A.shape[1]

    @property
    def n_controls(self) -> int:
        return self.B.shape[2]

    def __repr__(self) -> str:
        return (f"LQGame(N={self.n_players}, T={self.horizon}, n={self.n_states}, "
                f"m={self.n_controls})")
