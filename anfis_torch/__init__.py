"""anfis-torch: batched ANFIS in PyTorch and a learned Allegro in-hand manipulation planner.

The core (this package's top level): :class:`ANFIS` banks of S systems,
:func:`fit_hybrid` (Jang's hybrid rule), :class:`ANFISRegressor`.  Subpackages:
``robot`` (hand model, IK, analytical planner), ``data`` (the rotation data set),
``planner`` (the ANFIS planner), ``training`` (the ``train.py`` pipeline),
``fis`` (MATLAB ``.fis`` files).
"""

from .estimator import ANFISRegressor
from .hybrid import History, HybridLearner, fit_hybrid
from .lse import CholeskySolver, EighSolver, GramAccumulator, PooledRidgeSolver
from .membership import GaussMF, GBellMF, MembershipFunction, TrapMF, TriMF, make_membership
from .model import ANFIS
from .premise import AdamPremise, JangStep
from .rules import GridRules, grid_rule_index

__all__ = [
    "ANFIS",
    "ANFISRegressor",
    "fit_hybrid",
    "History",
    "HybridLearner",
    "GramAccumulator",
    "CholeskySolver",
    "EighSolver",
    "PooledRidgeSolver",
    "AdamPremise",
    "JangStep",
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
