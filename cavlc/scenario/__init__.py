"""The scenario language: YAML files, their JSON Schema, units, field paths and semantic checks.

- :mod:`~cavlc.scenario.yamlsource`: reading YAML safely, keeping where every value came from;
- :mod:`~cavlc.scenario.schema`: the JSON Schema and its errors told for people;
- :mod:`~cavlc.scenario.units`: quantities with units, to SI;
- :mod:`~cavlc.scenario.fields`: addressing a scenario's fields by YAML path (sweeps, overrides);
- :mod:`~cavlc.scenario.loader`: YAML -> schema -> frozen dataclasses (:mod:`cavlc.core.config`), and back;
- :mod:`~cavlc.scenario.checks`: the semantic rules the schema cannot express.

It builds the core's configuration and imports nothing above it (outputs,
experiments, the CLI). The loader's names are importable from here; they
are loaded on first use, so that a sweep worker that only needs
:mod:`~cavlc.scenario.fields` does not import YAML and JSON Schema.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cavlc.scenario.checks import check_semantics as check_semantics
    from cavlc.scenario.checks import environment_problems as environment_problems
    from cavlc.scenario.loader import load_scenario as load_scenario
    from cavlc.scenario.loader import load_source as load_source
    from cavlc.scenario.loader import solver_options as solver_options
    from cavlc.scenario.loader import to_document as to_document

_LAZY = {
    "load_scenario": "cavlc.scenario.loader",
    "load_source": "cavlc.scenario.loader",
    "solver_options": "cavlc.scenario.loader",
    "to_document": "cavlc.scenario.loader",
    "check_semantics": "cavlc.scenario.checks",
    "environment_problems": "cavlc.scenario.checks",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cavlc.scenario' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
