"""Test-suite settings. Property tests (hypothesis) run derandomised in CI (``CI`` set) so a
run passes or fails the same way every time; elsewhere they draw new examples each run, and
``HYPOTHESIS_PROFILE=ci`` reproduces CI."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "dev")
)
