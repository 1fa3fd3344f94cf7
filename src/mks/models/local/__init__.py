"""Local features for recognition: keypoints (uniform, ISS), FPFH descriptors, and detection by correspondence
grouping (geometric consistency, RANSAC, ICP), the PCL baseline beside point pair features."""
from mks.models.local.detector import CGDetector, CGModel, CGSettings
from mks.models.local.fpfh import fpfh, pair_angles, spfh
from mks.models.local.grouping import (Correspondences, geometric_consistency_groups, match_descriptors,
                                       ransac_pose)
from mks.models.local.keypoints import iss_keypoints, uniform_keypoints

__all__ = ["CGDetector", "CGModel", "CGSettings", "Correspondences", "fpfh", "geometric_consistency_groups",
           "iss_keypoints", "match_descriptors", "pair_angles", "ransac_pose", "spfh", "uniform_keypoints"]
