"""Fuzzing: generated valid and invalid Recordings through every estimator (tests/fuzzing.py).

CI runs a short profile (``IMUJOINT_FUZZ_EXAMPLES``, default 25 examples per property);
``python scripts/fuzz.py`` runs 10,000 per property and records the outcome in
docs/reliability.md.
"""

from __future__ import annotations

import os

import pytest
from fuzzing import corrupted, estimator_properties, recording_errors, recordings
from hypothesis import HealthCheck, given, settings

from estimators.registry import METHODS

EXAMPLES = int(os.environ.get("IMUJOINT_FUZZ_EXAMPLES", "25"))
_SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@_SETTINGS
@given(corrupted())
def test_recording_rejects_corrupted_input_with_input_error(case):
    recording_errors(case)


@pytest.mark.parametrize("name", list(METHODS))
def test_estimator_properties(name):
    settings(_SETTINGS, max_examples=EXAMPLES if name != "mhe_gtsam" else max(5, EXAMPLES // 5))(
        given(recordings())(lambda kw: estimator_properties(name, kw)))()
