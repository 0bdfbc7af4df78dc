"""The modalities aligned with each Garmage (paper §5.1, §6.1.3).

* :mod:`garmage.modalities.boundary` — boundary points of the alpha channel, lifted to 3D, resampled at
  a uniform 3D spacing, with sewing labels and ground-truth partners (GarmageJigsaw's targets);
* :mod:`garmage.modalities.pointcloud` — an occlusion-aware Poisson-disk point cloud with panel labels;
* :mod:`garmage.modalities.sketch` — line-art sketches (silhouette, seams, folds) from views on a circle,
  with NeRF-style camera parameters;
* :mod:`garmage.modalities.preview` — preview images (xyz-as-RGB tiles, point projections) for humans.

Captions are carried through from the garment metadata by the rasterize stage.
"""

from garmage.modalities.boundary import BoundaryPoints, boundary_points, extract_boundary_points, label_sewing
from garmage.modalities.pointcloud import PointCloud, sample_point_cloud, triangle_visibility
from garmage.modalities.sketch import Sketches, render_sketches

__all__ = [
    "BoundaryPoints", "boundary_points", "extract_boundary_points", "label_sewing",
    "PointCloud", "sample_point_cloud", "triangle_visibility", "Sketches", "render_sketches",
]
