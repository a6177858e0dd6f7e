"""Every notebook runs headless as a JupyterLab kernel runs it, shows its figures as images, and is kept
as a py:percent file without outputs.

Notebooks are kept as jupytext py:percent files under notebooks/ (reviewable diffs, no outputs). Each is
converted in memory and executed with nbclient in its own kernel with JUGGLELIB_TEST_MODE=1 (read through
:func:`jugglelib.notebook.running_as_test` to shorten long cells) and **without** MPLBACKEND, so matplotlib
uses the kernel's inline backend as in JupyterLab. Each notebook must produce exactly its number of image
outputs, no bare ``<Figure ...>`` text where a figure belongs, and no Markdown table printed as text.
"""

import os
from pathlib import Path

import jupytext
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

from jugglelib.notebook import TEST_MODE_VARIABLE

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("[0-9]*.py"))
# image outputs each notebook shows (01: the spline segment; 02: 7 figures of the derivation; 03: 5 inline
# figures, the 5 committed PNGs and the robustness heat map; 04: the session's learning curve and rollout
# plots)
IMAGES = {"01_via_point_tuning": 1, "02_ereps_derivation": 7, "03_sim_learning": 11, "04_robot_session": 2}


def run_notebook(path: Path, timeout: int = 600):
    """Execute the py:percent notebook at ``path`` in test mode, as a JupyterLab kernel would run it."""
    notebook = jupytext.read(path)
    saved = {name: os.environ.pop(name, None) for name in ("MPLBACKEND", TEST_MODE_VARIABLE)}
    os.environ[TEST_MODE_VARIABLE] = "1"  # inherited by the kernel nbclient starts; MPLBACKEND is not set
    try:
        NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        ).execute()
    finally:
        for name, value in saved.items():
            os.environ.pop(name, None)
            if value is not None:
                os.environ[name] = value
    return notebook


def outputs(notebook):
    return [output for cell in notebook.cells for output in cell.get("outputs", [])]


def image_count(notebook) -> int:
    return sum("image/png" in output.get("data", {}) for output in outputs(notebook))


def bare_figures(notebook) -> list[str]:
    """Text outputs that are a figure's repr instead of its image."""
    found = []
    for output in outputs(notebook):
        data = output.get("data", {})
        text = output.get("text", "") + data.get("text/plain", "")
        if "<Figure" in text and "image/png" not in data:
            found.append(text[:120])
    return found


def tables_as_text(notebook) -> list[str]:
    """Markdown tables printed as source (stream or plain-text output) instead of rendered."""
    found = []
    for output in outputs(notebook):
        data = output.get("data", {})
        text = output.get("text", "") if output.get("output_type") == "stream" else ""
        if "text/markdown" not in data and "text/html" not in data:
            text += data.get("text/plain", "")
        if "|---|" in text:
            found.append(text[:120])
    return found


@pytest.fixture(scope="module", params=NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def executed(request):
    return request.param, run_notebook(request.param)


@pytest.mark.slow
def test_notebook_runs_headless_and_shows_its_figures(executed):
    path, notebook = executed
    assert not bare_figures(notebook), f"{path.name} shows figures as text: {bare_figures(notebook)}"
    assert not tables_as_text(notebook), (
        f"{path.name} prints Markdown tables as text: {tables_as_text(notebook)}"
    )
    assert image_count(notebook) == IMAGES[path.stem], (
        f"{path.name} shows {image_count(notebook)} images, expected {IMAGES[path.stem]}"
    )


def test_every_notebook_has_an_image_count():
    assert sorted(IMAGES) == [p.stem for p in NOTEBOOKS]


@pytest.mark.slow
def test_a_figure_without_the_inline_backend_is_caught(tmp_path):
    """The checks above fail on a notebook that displays a Figure before pyplot activated a backend (the
    bug this test file guards against), and pass once the notebook turns the inline backend on."""
    body = "# %%\nfrom matplotlib.figure import Figure\nfig = Figure()\nfig.add_subplot().plot([0, 1])\nfig\n"
    bare = tmp_path / "98_bare.py"
    bare.write_text(body)
    notebook = run_notebook(bare, timeout=120)
    assert bare_figures(notebook) and image_count(notebook) == 0
    inline = tmp_path / "98_inline.py"
    inline.write_text("# %%\n# %matplotlib inline\n" + body.removeprefix("# %%\n"))
    notebook = run_notebook(inline, timeout=120)
    assert not bare_figures(notebook) and image_count(notebook) == 1


@pytest.mark.slow
def test_a_printed_markdown_table_is_caught(tmp_path):
    path = tmp_path / "97_table.py"
    path.write_text(
        "# %%\nprint('| a | b |\\n|---|---|\\n| 1 | 2 |')\n"
        "# %%\nfrom IPython.display import Markdown, display\ndisplay(Markdown('| a | b |\\n|---|---|\\n| 1 | 2 |'))\n"
    )
    assert len(tables_as_text(run_notebook(path, timeout=120))) == 1


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_kept_as_py_percent_without_outputs(path):
    text = path.read_text()
    assert "format_name: percent" in text, f"{path.name} is not a jupytext py:percent file"
    assert "# %%" in text
    notebook = jupytext.read(path)
    assert all(not cell.get("outputs") for cell in notebook.cells)
    assert not list(path.parent.glob(f"{path.stem}.ipynb")), "committed .ipynb next to the py:percent file"
    # the header records the filters of notebooks/jupytext.toml, so a save from JupyterLab rewrites the
    # file unchanged (tests/test_jupyterlab.py saves each notebook from a browser and compares)
    assert jupytext.writes(notebook, fmt="py:percent") == text, f"{path.name} is not in jupytext's own layout"


def test_a_raising_notebook_fails(tmp_path):
    bad = tmp_path / "99_raises.py"
    bad.write_text("# %%\nraise RuntimeError('boom')\n")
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


def test_the_repository_root_is_found_through_one_helper(tmp_path):
    """From notebooks/ (JupyterLab, this suite) or the root, one helper finds the checkout; no notebook
    builds the path from the working folder itself."""
    from jugglelib.notebook import repository_root

    root = Path(__file__).parents[1]
    assert repository_root(root / "notebooks") == root.resolve() == repository_root(root)
    with pytest.raises(FileNotFoundError, match="not inside a jugglelib checkout"):
        repository_root(tmp_path)
    for path in NOTEBOOKS:
        code = "\n".join(c.source for c in jupytext.read(path).cells if c.cell_type == "code")
        assert "Path.cwd()" not in code and "repository_root()" in code, path.name
