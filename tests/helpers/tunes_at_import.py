"""A module that tunes malloc when imported: the mutation tests/common/test_imports.py must catch."""

from common.service import tune_malloc

tune_malloc()
