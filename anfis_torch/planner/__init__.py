"""The learned in-hand rotation planner: ANFIS-PP feeding ANFIS-IK (DESIGN §5)."""

from .anfis_planner import AXES, PP_KEYS, ANFISPlanner, pp_key

__all__ = ["ANFISPlanner", "AXES", "PP_KEYS", "pp_key"]
