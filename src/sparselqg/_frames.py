"""Results as pandas tables (``Rollouts.to_pandas``, ``EstimatorDesign.to_pandas``).

pandas is not a dependency of sparselqg: it is imported when a table is asked for,
and its absence is one line saying how to install it. The tables follow
python-control's ``TimeResponseData.to_pandas``: one row per time step (and per
rollout, agent or sensor, as a MultiIndex), one column per signal, a signal's
entries named ``x[0]``, ``x[1]``, ...
"""

from __future__ import annotations

import numpy as np

from .errors import MissingDependencyError

__all__ = ["require_pandas", "table", "signal_columns"]


def require_pandas(what: str):
    """The pandas module, or a :class:`~sparselqg.errors.MissingDependencyError`
    naming ``what`` needed it and the install command."""
    try:
        import pandas
    except ImportError:
        raise MissingDependencyError(f"{what} needs pandas, which is not installed: "
                                     "pip install pandas") from None
    return pandas


def signal_columns(name: str, values: np.ndarray) -> dict[str, np.ndarray]:
    """``{"name[0]": values[..., 0], ...}``: one column per entry of the last axis,
    each flattened in C order (the order of :func:`table`'s index)."""
    return {f"{name}[{k}]": values[..., k].ravel() for k in range(values.shape[-1])}


def table(what: str, levels: dict[str, int], columns: dict[str, np.ndarray]):
    """A DataFrame whose index is every combination of ``levels`` (name -> count,
    the first varying slowest, as C order flattens) and whose columns are ``columns``."""
    pandas = require_pandas(what)
    index = pandas.MultiIndex.from_product([range(count) for count in levels.values()],
                                           names=list(levels))
    if len(levels) == 1:
        index = index.get_level_values(0)
    return pandas.DataFrame(columns, index=index)
