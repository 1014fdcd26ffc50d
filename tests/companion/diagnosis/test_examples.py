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


#: Public functions of companion.diagnosis (its ``__all__``) that must show an example.
WITH_EXAMPLES = (
    "companion.diagnosis.features.analyse_session",
    "companion.diagnosis.features.analyse_sessions",
    "companion.diagnosis.features.SessionAccumulator",
    "companion.diagnosis.decision.decide",
    "companion.diagnosis.baseline.Baseline.from_sessions",
    "companion.diagnosis.baseline.Baseline.default",
    "companion.diagnosis.config.null_space_pattern",
    "companion.diagnosis.config.quad_x_mixer",
    "companion.diagnosis.plan.plan_for_session",
    "companion.diagnosis.lockin.lockin_fit",
)


def test_the_public_functions_show_examples() -> None:
    finder = doctest.DocTestFinder()
    names = {t.name for m in MODULES for t in finder.find(importlib.import_module(m)) if t.examples}
    missing = [n for n in WITH_EXAMPLES if n not in names]
    assert not missing, f"lost their Examples: {missing}"
