"""The public surface of sparselqg.nonlinear (issue 30, item 5): every name of its
``__all__`` has a docstring and a page in the API reference (tests/test_docs.py
checks the pages list exactly ``__all__``), and every public function or class that
takes a user's input has its bad input catalogued in docs/errors.md (tests/
error_cases*.py, each case's message checked by tests/test_errors.py)."""

from __future__ import annotations

import inspect

import pytest

import sparselqg.nonlinear as nl
from error_cases import CASES

#: Public names that take no input of a user's to refuse, and why.
NO_INPUT_TO_REFUSE = {
    # results, made by the library
    "ILQResult": "solve_ilq_game's result", "Iteration": "one of ILQResult.history",
    "Certificate": "certify's result", "RecedingHorizonResult": "receding_horizon's result",
    "NonlinearDesign": "design_about_nominal's result",
    "NonlinearMonteCarlo": "monte_carlo's result", "Consistency": "consistency's result",
    "SensorAudit": "audit_sensors' result",
    # inputs checked where they are used
    "ILQOptions": "its values are checked by solve_ilq_game (the nonlinear-* cases)",
    "linearized_game": "it takes the solver's own Approximation",
    "wrap_angle": "every real array is an angle",
}


def test_every_public_name_has_a_docstring():
    missing = [name for name in nl.__all__
               if not (inspect.getdoc(getattr(nl, name)) or "").strip()]
    assert not missing, f"sparselqg.nonlinear names without a docstring: {missing}"


@pytest.mark.parametrize("name", [n for n in nl.__all__ if n not in NO_INPUT_TO_REFUSE])
def test_every_public_function_has_its_bad_input_catalogued(name):
    where = [case.id for case in CASES
             if case.where == name or case.where.startswith((f"{name}.", f"{name} "))]
    assert where, f"no error case in tests/error_cases*.py refuses bad input to {name}"


def test_the_exemptions_are_public_names():
    assert set(NO_INPUT_TO_REFUSE) <= set(nl.__all__)
