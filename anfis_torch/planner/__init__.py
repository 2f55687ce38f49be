"""The learned in-hand rotation planner: ANFIS-PP feeding ANFIS-IK (DESIGN §5)."""

from .anfis_planner import AXES, PP_FRAMES, PP_KEYS, ANFISPlanner, pp_key, pp_origin

__all__ = ["ANFISPlanner", "AXES", "PP_FRAMES", "PP_KEYS", "pp_key", "pp_origin"]
