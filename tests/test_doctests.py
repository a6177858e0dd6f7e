"""The examples in the core modules' docstrings run as written (doctest), so they cannot go stale."""

import doctest
import importlib

import pytest

#: the core modules (layer 0, docs/architecture.md) whose docstrings carry examples
MODULES = [
    "jugglelib.asktell",
    "jugglelib.objective",
    "jugglelib.ereps",
    "jugglelib.policy",
    "jugglelib.reward",
    "jugglelib.safety",
    "jugglelib.spline",
    "jugglelib.validate",
]


@pytest.mark.parametrize("name", MODULES)
def test_the_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} fail"


@pytest.mark.parametrize("name", MODULES)
def test_no_example_is_skipped(name):
    """An example that does not run is not an example: the core modules skip none."""
    finder = doctest.DocTestFinder()
    skipped = [
        test.name
        for test in finder.find(importlib.import_module(name))
        for example in test.examples
        if example.options.get(doctest.SKIP)
    ]
    assert not skipped, f"{name} skips examples in {skipped}"
