"""The import graph follows the layers of docs/architecture.md: no upward imports, argparse only in the CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jugglelib"

#: The first matching prefix decides a module's layer (docs/architecture.md).
LAYERS: list[tuple[str, int]] = [
    ("jugglelib.cli", 3),
    ("jugglelib.__main__", 3),
    ("jugglelib.sim", 1),
    ("jugglelib.tracking", 1),
    *(
        (f"jugglelib.{name}", 0)
        for name in (
            "validate",
            "blas",
            "io",
            "kinds",
            "seeds",
            "wam",
            "spline",
            "policy",
            "safety",
            "reward",
            "objective",
            "ereps",
            "ereps_generic",
            "asktell",
            "baselines",
            "learners",
            "derivation",
        )
    ),
    ("jugglelib", 2),  # everything else: learning, experiments, robot, viz, tuning, session, ...
]


def layer(module: str) -> int:
    for prefix, level in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            return level
    raise AssertionError(f"{module} is not a jugglelib module")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path, name: str) -> list[tuple[str, int]]:
    """(imported module, line) for every import in the file, at any depth, relative ones resolved."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.append((base, node.lineno))
            # `from jugglelib import sim` imports the module jugglelib.sim
            found += [(f"{base}.{alias.name}", node.lineno) for alias in node.names if base == "jugglelib"]
    return found


def upward_imports(path: Path, name: str) -> list[str]:
    own = layer(name)
    return [
        f"line {line}: {target} (layer {layer(target)})"
        for target, line in imports(path, name)
        if target.startswith("jugglelib.") and layer(target) > own
    ]


def argparse_imports(path: Path, name: str) -> list[int]:
    return [line for target, line in imports(path, name) if target == "argparse" and layer(name) < 3]


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    for path in MODULES:
        layer(module_name(path))


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_no_module_imports_a_layer_above_its_own(path):
    name = module_name(path)
    assert not upward_imports(path, name), f"{name} (layer {layer(name)}) imports upward"


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_only_the_command_line_uses_argparse(path):
    assert not argparse_imports(path, module_name(path))


def test_the_checks_see_an_upward_import_and_argparse_in_a_function(tmp_path):
    """The checks can fail: a core module importing the simulation or argparse inside a function is caught."""
    probe = tmp_path / "policy.py"
    probe.write_text(
        "def late():\n    import argparse\n    from jugglelib import sim\n    from .sim import rollout\n"
    )
    assert len(upward_imports(probe, "jugglelib.policy")) == 2  # jugglelib.sim, absolute and relative
    assert argparse_imports(probe, "jugglelib.policy") == [2]
