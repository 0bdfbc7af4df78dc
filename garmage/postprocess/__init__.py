"""Garmage -> simulation-ready garment (paper §5.3), one module per step.

:mod:`~garmage.postprocess.contours` (sub-pixel panel outlines) -> :mod:`~garmage.postprocess.vectorize`
(corners, B-spline edges) -> :mod:`~garmage.postprocess.seams` (point stitches -> curve-to-curve seams,
equal point counts) -> :mod:`~garmage.postprocess.mesh` (constrained Delaunay, bilinear 3D lift) ->
:mod:`~garmage.postprocess.assemble` (:func:`garment_from_garmage`). :mod:`~garmage.postprocess.metrics`
holds the measures of a reconstruction (Panel-IoU, Chamfer, Stitch-F1, area ratios).
"""

from garmage.postprocess.assemble import PAPER_PARTICLE_DISTANCE, Reconstruction, garment_from_garmage, reconstruct

__all__ = ["PAPER_PARTICLE_DISTANCE", "Reconstruction", "garment_from_garmage", "reconstruct"]
