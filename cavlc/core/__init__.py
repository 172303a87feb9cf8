"""The pure core: dynamics, TCAV planner, CHDV MPCs, QP boundary, closed loop, safety check.

Nothing here reads files or imports yaml, jsonschema, typer or rerun: every
function receives a :class:`cavlc.core.config.Scenario` (or parts of it).
"""
