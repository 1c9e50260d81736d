"""The robots of the fleet as built: sizes, wheels, marker and palette (DESIGN §7).

These are facts about the physical robots that the world (which builds them), central (which
tracks and drives them) and the applications share, in SI units. Pure code.
"""

from __future__ import annotations

import colorsys

ROBOT_RADIUS_M = 0.05
ROBOT_DIAMETER_M = 2.0 * ROBOT_RADIUS_M
WHEEL_RADIUS_M = 0.025
WHEEL_SPACING_M = 0.09
WHEEL_WIDTH_M = 0.01
#: Height of the colored top plate above the floor (what the camera tracks).
PLATE_HEIGHT_M = 0.0545
#: The heading cue lies this far above the plate.
CUE_LIFT_M = 0.001
#: Half the width of the heading-cue stripe (center to front rim).
CUE_HALF_WIDTH_M = 0.36 * ROBOT_RADIUS_M
#: The wheel motors' speed limit; commands beyond it are clamped by the robot.
MAX_WHEEL_SPEED_RAD_S = 20.0

#: Robots the palette can tell apart (and the world can build).
MAX_ROBOTS = 16
#: Palette order: bit-reversed hue indices, so the first n colors are as far apart as possible.
_HUE_ORDER = (0, 8, 4, 12, 2, 10, 6, 14, 1, 9, 5, 13, 3, 11, 7, 15)


def robot_hue_deg(k: int) -> float:
    """Nominal hue (degrees, 0-360) of robot ``k``'s top plate."""
    if not 0 <= k < MAX_ROBOTS:
        raise ValueError(f"robot index must be in 0..{MAX_ROBOTS - 1}, got {k}")
    return _HUE_ORDER[k] * 360.0 / MAX_ROBOTS


def robot_rgb(k: int) -> tuple[float, float, float]:
    """Top-plate color of robot ``k`` as RGB in ``[0, 1]`` (full saturation and value)."""
    r, g, b = colorsys.hsv_to_rgb(robot_hue_deg(k) / 360.0, 1.0, 1.0)
    return (r, g, b)
