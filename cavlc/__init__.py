"""cavlc: cooperative CAV lane change in mixed traffic (Du et al., TRB 2021)."""

__version__ = "0.1.0"
