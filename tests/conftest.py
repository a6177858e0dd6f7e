"""Shared test settings: hypothesis profiles (``HYPOTHESIS_PROFILE=soak`` for long fuzzing runs)."""

import os
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("soak", deadline=None, max_examples=10_000, suppress_health_check=list(HealthCheck))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture
def run_cli(capsys, monkeypatch):
    """``python -m jugglelib ARGS`` in this process, from the repository root: ``run_cli(*args)`` returns
    the exit code (argparse's usage errors included) and what was printed, as ``returncode``, ``stdout``
    and ``stderr``."""
    from jugglelib.cli import main

    monkeypatch.chdir(Path(__file__).resolve().parents[1])

    def run(*args) -> SimpleNamespace:
        capsys.readouterr()
        try:
            code = main([str(arg) for arg in args])
        except SystemExit as exc:  # argparse's usage errors
            code = exc.code
        captured = capsys.readouterr()
        return SimpleNamespace(returncode=code, stdout=captured.out, stderr=captured.err)

    return run
