"""Shared test settings: the hypothesis profiles.

"ci" (the default, `make test`): a bounded, derandomized number of examples so that CI is
fast and reproducible. "deep" (`make test-deep`, DIESELZ_DEEP=1): thousands of examples.
Tests that want a different budget in each profile read ``DEEP``.
"""

import os

from hypothesis import HealthCheck, settings

DEEP = os.environ.get("DIESELZ_DEEP", "") not in ("", "0")

_common = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("ci", max_examples=100, derandomize=True, print_blob=True, **_common)
settings.register_profile("deep", max_examples=2000, print_blob=True, **_common)
settings.load_profile("deep" if DEEP else "ci")
