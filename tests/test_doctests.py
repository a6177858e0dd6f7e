"""The examples in the core modules' docstrings run as written (doctest), so they cannot go stale."""

import doctest
import importlib

import pytest

#: the core modules (layer 0, docs/architecture.md) whose docstrings carry examples
MODULES = [
    "jugglelib.asktell",
    "jugglelib.ereps",
    "jugglelib.policy",
    "jugglelib.reward",
    "jugglelib.safety",
    "jugglelib.spline",
]


@pytest.mark.parametrize("name", MODULES)
def test_the_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} fail"
