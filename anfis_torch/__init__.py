"""anfis-torch: batched ANFIS in PyTorch and a learned Allegro in-hand manipulation planner."""

from .membership import GaussMF, GBellMF, MembershipFunction, TrapMF, TriMF, make_membership
from .model import ANFIS
from .rules import GridRules, grid_rule_index

__all__ = [
    "ANFIS",
    "GBellMF",
    "GaussMF",
    "TriMF",
    "TrapMF",
    "MembershipFunction",
    "make_membership",
    "GridRules",
    "grid_rule_index",
]

__version__ = "0.1.0"
