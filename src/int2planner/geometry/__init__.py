"""The geometry core, below everything else: angles, frames, polylines and oriented boxes.

One convention each: angles wrap to (-pi, pi]; box corners come in nuPlan's order
(:class:`Corner`); frames are poses (x, y, heading) in metres and radians.
"""

from int2planner.geometry.angles import angle_diff, wrap_angle
from int2planner.geometry.boxes import Corner, box_corners, boxes_overlap, relative_angle
from int2planner.geometry.frames import (
    arc_length,
    from_frame,
    interp_polyline,
    project_to_polyline,
    rotate_from_frame,
    rotate_to_frame,
    tangent_at,
    to_frame,
)

__all__ = [
    "Corner",
    "angle_diff",
    "arc_length",
    "box_corners",
    "boxes_overlap",
    "from_frame",
    "interp_polyline",
    "project_to_polyline",
    "relative_angle",
    "rotate_from_frame",
    "rotate_to_frame",
    "tangent_at",
    "to_frame",
    "wrap_angle",
]
