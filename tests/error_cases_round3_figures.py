"""Issue 28's figures and sensor names: where ``sensor_targets`` goes when it is given
to the observation model. The format is that of ``error_cases.py``."""

from __future__ import annotations

from error_cases import Case, obs
from sparselqg.errors import SparseLQGError

CASES = [
    Case("figures-observations-sensor-targets", "Observations",
         "sensor_targets given to the observation model (where a scenario file has it)",
         lambda tmp: obs(sensor_targets=[[0, 1], [1, 0]]), SparseLQGError,
         "Observations takes no sensor_targets (a scenario file's [observations] table holds "
         "them, but in Python they belong to what reads them): give them to "
         "ControlAdaptiveRegularization(L1, L2, sensor_targets=...) or to "
         "sparselqg.scenarios.Scenario(..., sensor_targets=...)"),
]

CLI_CASES: list = []
