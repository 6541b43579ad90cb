"""Maximum safe screw diameter from the CT (DESIGN.md, "assess"): bone mask, distance map, queries.

``Assessor.for_volume(volume, cfg.assessment, cache_dir)`` loads (or builds, seconds, and
caches) the CT's distance map; its queries then take microseconds and may run on any
thread. Units mm, frame the CT's LPS.
"""

from engine.assessment.assessor import (Assessor, LengthResult, TrajectoryAssessment,
                                        achieved_diameters, unit_axis,
                                        unit_direction)
from engine.assessment.mask import AssessmentError, MaskParams, bone_mask
from engine.assessment.cache import load_or_build
from engine.assessment.distance_map import DistanceMap, build_distance_map

__all__ = ["AssessmentError", "Assessor", "DistanceMap", "LengthResult", "MaskParams",
           "TrajectoryAssessment", "achieved_diameters", "bone_mask", "build_distance_map",
           "load_or_build", "unit_axis", "unit_direction"]
