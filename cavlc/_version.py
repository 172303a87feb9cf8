"""The version of cavlc: the one place it is written (``pyproject.toml`` reads it, ``[tool.hatch.version]``).

Its own module, in the bottom layer, so that what records it (provenance, trace metadata) need not
import the package's face (``cavlc/__init__.py``, which re-exports the API of the top layer).
"""

__version__ = "0.1.0"
