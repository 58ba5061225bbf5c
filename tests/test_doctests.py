"""Every example in the docstrings runs and gives what it shows."""

import doctest
import importlib
import inspect
import pkgutil

import pytest

import polyformation

MODULES = sorted(m.name for m in pkgutil.walk_packages(polyformation.__path__, "polyformation."))


@pytest.mark.parametrize("name", ["polyformation"] + MODULES)
def test_doctests(name):
    mod = importlib.import_module(name)
    result = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


def test_every_public_function_has_an_example():
    missing = []
    for name in MODULES:
        mod = importlib.import_module(name)
        for attr in getattr(mod, "__all__", []):
            obj = getattr(mod, attr)
            if inspect.isfunction(obj) and ">>>" not in (obj.__doc__ or ""):
                missing.append(f"{name}.{attr}")
    assert not missing, missing


def test_scenario_reference_is_up_to_date():
    """docs/scenario-reference.md is generated from the schema; regenerate it when this fails:
    python -m polyformation.io.schema_doc > docs/scenario-reference.md"""
    from pathlib import Path

    from polyformation.io.schema_doc import scenario_reference

    page = Path(__file__).parent.parent / "docs" / "scenario-reference.md"
    assert page.read_text() == scenario_reference()
