"""Nut Assembly: the square nut onto the square peg, the round nut onto the round peg."""

from tasks.nut_assembly.task import NutAssembly

__all__ = ["NutAssembly"]
