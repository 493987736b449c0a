"""LTLf formulas, their finite-trace semantics, and DFA compilation. Pure Python, no torch."""

from .dfa import DFA, DFAError

__all__ = ["DFA", "DFAError"]
