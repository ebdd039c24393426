"""Left only for tests/error_cases_numerics.py, which is to import
``rank_deficient_step`` from conftest (where the shared builders are); then delete this."""

from conftest import rank_deficient_step  # noqa: F401
