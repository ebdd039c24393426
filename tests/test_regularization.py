"""The regularisation schedules' labels.

Tests sparselqg.regularization.
"""

from __future__ import annotations

import pytest

import sparselqg as sl


@pytest.mark.parametrize(("first", "second"), [
    (sl.ControlAdaptiveRegularization(1000.0001, 250.0),
     sl.ControlAdaptiveRegularization(1000.0004, 250.0)),
    (sl.ControlAdaptiveRegularization(1234567, 1.0),
     sl.ControlAdaptiveRegularization(1234568, 1.0)),
    (sl.ControlAdaptiveRegularization(1.0, 1.0), sl.ControlAdaptiveRegularization(1.0, 1.0, 1e-6)),
    (sl.ConstantRegularization(1000.0001), sl.ConstantRegularization(1000.0004)),
])
def test_distinct_schedules_from_the_api_have_distinct_labels(first, second):
    assert first.label() != second.label()
