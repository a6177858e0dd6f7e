"""Every notebook runs headless, in test mode, and a notebook that raises fails the suite.

Notebooks are kept as jupytext py:percent files under notebooks/ (reviewable diffs, no outputs). Each is
converted in memory and executed with nbclient in its own kernel with JUGGLELIB_TEST_MODE=1, which the
notebooks read through :func:`jugglelib.notebook.running_as_test` to shorten long cells.
"""

import os
from pathlib import Path

import jupytext
import pytest
from nbclient import NotebookClient

from jugglelib.notebook import TEST_MODE_VARIABLE

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("[0-9]*.py"))


def run_notebook(path: Path, timeout: int = 600) -> None:
    notebook = jupytext.read(path)
    os.environ[TEST_MODE_VARIABLE] = "1"  # inherited by the kernel nbclient starts
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        ).execute()
    finally:
        os.environ.pop(TEST_MODE_VARIABLE, None)


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_headless(path):
    run_notebook(path)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_kept_as_py_percent_without_outputs(path):
    text = path.read_text()
    assert "format_name: percent" in text, f"{path.name} is not a jupytext py:percent file"
    assert "# %%" in text
    notebook = jupytext.read(path)
    assert all(not cell.get("outputs") for cell in notebook.cells)
    assert not list(path.parent.glob(f"{path.stem}.ipynb")), "committed .ipynb next to the py:percent file"


def test_a_raising_notebook_fails(tmp_path):
    bad = tmp_path / "99_raises.py"
    bad.write_text("# %%\nraise RuntimeError('boom')\n")
    from nbclient.exceptions import CellExecutionError

    with pytest.raises(CellExecutionError, match="boom"):
        run_notebook(bad, timeout=120)


def test_test_mode_is_read_through_one_helper(monkeypatch):
    from jugglelib.notebook import choose, running_as_test

    monkeypatch.delenv(TEST_MODE_VARIABLE, raising=False)
    assert not running_as_test() and choose(20, 2) == 20
    monkeypatch.setenv(TEST_MODE_VARIABLE, "1")
    assert running_as_test() and choose(20, 2) == 2
    for path in NOTEBOOKS:
        code = "\n".join(c.source for c in jupytext.read(path).cells if c.cell_type == "code")
        assert "environ" not in code and "getenv" not in code, f"{path.name} reads the environment directly"
