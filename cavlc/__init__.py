"""cavlc: cooperative CAV lane change in mixed traffic (Du et al., TRB 2021).

The Python API (``docs/api.md``): :func:`load_scenario`, :func:`run`, :func:`sweep`,
:func:`read_results`, with :func:`with_preset`, :func:`sample_of` and :func:`readings`; user errors are
:class:`ScenarioError` (bad scenario input, with diagnostics) and :class:`CavlcError`. The names load on
first use: ``import cavlc`` imports neither numpy nor the solvers.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from cavlc._version import __version__
from cavlc.errors import CavlcError, ScenarioError

if TYPE_CHECKING:
    from cavlc.api import Run as Run
    from cavlc.api import load_scenario as load_scenario
    from cavlc.api import read_results as read_results
    from cavlc.api import readings as readings
    from cavlc.api import run as run
    from cavlc.api import sample_of as sample_of
    from cavlc.api import sweep as sweep
    from cavlc.api import with_preset as with_preset


_API = ("Run", "load_scenario", "read_results", "readings", "run", "sample_of", "sweep", "with_preset")

__all__ = ["CavlcError", "ScenarioError", "__version__", *_API]


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(importlib.import_module("cavlc.api"), name)
    raise AttributeError(f"module 'cavlc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
