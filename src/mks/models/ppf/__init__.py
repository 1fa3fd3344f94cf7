"""Point pair feature detection and 6-D pose (Drost et al. 2010), refined by ICP and verified.

Point-pair-feature matching with Hough voting is covered by MVTec patents EP 2385483 and US 8830229; check
their status before commercial use.
"""
from mks.models.ppf.detector import Detection, DetectionResult, MatchSettings, PPFDetector, scene_viewpoint
from mks.models.ppf.feature import local_frames, planar_angles, point_pair_features, quantize_features
from mks.models.ppf.model import ModelSettings, PPFModel
from mks.models.ppf.occlusion import occlusion_aware_score
from mks.models.ppf.sampling import voxel_subsample

__all__ = ["Detection", "DetectionResult", "MatchSettings", "ModelSettings", "PPFDetector", "PPFModel",
           "local_frames", "planar_angles", "point_pair_features", "quantize_features",
           "scene_viewpoint", "voxel_subsample"]
