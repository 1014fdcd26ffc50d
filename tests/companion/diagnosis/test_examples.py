"""The Examples in the diagnosis core's docstrings run and print what they show."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import companion.diagnosis

MODULES = sorted(
    m.name for m in pkgutil.iter_modules(companion.diagnosis.__path__, "companion.diagnosis.")
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    failed, _attempted = doctest.testmod(module, optionflags=doctest.ELLIPSIS, verbose=False)
    assert failed == 0, f"{failed} example(s) in {name} failed (see the output above)"


def test_the_examples_exist() -> None:
    finder = doctest.DocTestFinder()
    plan = importlib.import_module("companion.diagnosis.plan")
    assert any(t.examples for t in finder.find(plan)), "plan_for_session lost its Examples"
