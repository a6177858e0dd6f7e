"""Helpers the notebooks share.

The notebooks run in two modes: interactively (full-length cells) and headless in the test suite, where
long cells are shortened. The single switch is the environment variable ``JUGGLELIB_TEST_MODE``; every
notebook reads it through :func:`running_as_test`, never directly.
"""

from __future__ import annotations

import os

TEST_MODE_VARIABLE = "JUGGLELIB_TEST_MODE"


def running_as_test() -> bool:
    """True when the notebook runs headless in the test suite (``JUGGLELIB_TEST_MODE`` set to 1/true/yes)."""
    value = os.environ.get(TEST_MODE_VARIABLE, "").strip().lower()
    return value in {"1", "true", "yes", "on"}


def choose(full, quick):
    """Return ``quick`` in test mode and ``full`` otherwise (e.g. ``n_episodes = choose(20, 2)``)."""
    return quick if running_as_test() else full
