"""The stages that follow training, each reading and writing a run directory."""

from symctl.pipeline.equations import EquationsResult, export_equations, rethreshold

__all__ = ["EquationsResult", "export_equations", "rethreshold"]
