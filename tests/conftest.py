"""Test-wide settings: in CI, Hypothesis draws the same examples every run (a red CI is then
reproducible and not luck); elsewhere it draws new ones, which is how it finds new cases."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
