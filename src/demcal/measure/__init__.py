"""demcal.measure: the repose angle of a pile, from DEM particles or from a side photo.

    from demcal.measure import measure_repose_angle, read_pile, measure_repose_photo
    m = measure_repose_angle(positions, radii, plate_z=0.0, n_sectors=24)
    m.angle_deg, m.angle_x_deg, m.angle_y_deg, m.all_round_mean_deg, m.to_dict()
"""

from demcal.measure.fitting import LineFit, robust_line_fit
from demcal.measure.io import read_pile
from demcal.measure.photo import PhotoReposeMeasurement, measure_repose_photo
from demcal.measure.repose import DirectionFit, ReposeMeasurement, measure_repose_angle

__all__ = [
    "DirectionFit",
    "LineFit",
    "PhotoReposeMeasurement",
    "ReposeMeasurement",
    "measure_repose_angle",
    "measure_repose_photo",
    "read_pile",
    "robust_line_fit",
]
