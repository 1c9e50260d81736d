"""The robots' and the floor's geometry as files pybullet loads: OBJ meshes and the robot URDF.

TinyRenderer smooths cylinder caps, so the colored top plate and the heading cue are flat
meshes; the robot's base inertial origin is at ``0 0 0`` (pybullet reports the base pose
there); the casters are raised 1 mm and frictionless so the weight rests on the wheels
(DESIGN §7). Sizes come from :mod:`fleet.core.robot`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fleet.core.robot import (
    CUE_LIFT_M,
    PLATE_HEIGHT_M,
    ROBOT_RADIUS_M,
    WHEEL_RADIUS_M,
    WHEEL_SPACING_M,
    WHEEL_WIDTH_M,
)

CASTER_RADIUS_M = 0.008
CASTER_LIFT_M = 0.001
BASE_MASS_KG = 0.4
WHEEL_MASS_KG = 0.03
CHASSIS_RGB = (0.72, 0.72, 0.72)
CUE_RGB = (1.0, 1.0, 1.0)


def write_obj(path: Path, vertices: list[tuple[float, float, float]],
               faces: list[tuple[int, ...]]) -> None:
    """A flat, upward-facing OBJ mesh (faces counter-clockwise seen from above, 0-based)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines.append("vn 0 0 1")
    for f in faces:
        lines.append("f " + " ".join(f"{i + 1}//1" for i in f))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def quads_obj(path: Path, rects: list[tuple[float, float, float, float]], z_m: float) -> None:
    """Axis-aligned rectangles ``(x0, y0, x1, y1)`` at height ``z_m`` as one mesh."""
    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, ...]] = []
    for x0, y0, x1, y1 in rects:
        i = len(verts)
        verts += [(x0, y0, z_m), (x1, y0, z_m), (x1, y1, z_m), (x0, y1, z_m)]
        faces += [(i, i + 1, i + 2), (i, i + 2, i + 3)]
    write_obj(path, verts, faces)


def discs_obj(path: Path, centers: np.ndarray, radius_m: float, z_m: float,
               segments: int = 32) -> None:
    verts: list[tuple[float, float, float]] = []
    faces: list[tuple[int, ...]] = []
    for cx, cy in centers:
        i0 = len(verts)
        verts.append((float(cx), float(cy), z_m))
        for s in range(segments):
            a = 2.0 * math.pi * s / segments
            verts.append((float(cx) + radius_m * math.cos(a), float(cy) + radius_m * math.sin(a),
                          z_m))
        for s in range(segments):
            faces.append((i0, i0 + 1 + s, i0 + 1 + (s + 1) % segments))
    write_obj(path, verts, faces)


def cue_obj(path: Path, radius_m: float, half_width_m: float, segments: int = 8) -> None:
    """The heading cue: the stripe ``0 <= x, |y| <= half_width_m`` clipped to the plate disc."""
    a0 = math.asin(half_width_m / radius_m)
    rim = [(radius_m * math.cos(a), radius_m * math.sin(a), 0.0)
           for a in np.linspace(-a0, a0, segments + 1)]
    verts = [(0.0, -half_width_m, 0.0), *rim, (0.0, half_width_m, 0.0)]
    faces: list[tuple[int, ...]] = [(0, i, i + 1) for i in range(1, len(verts) - 1)]
    write_obj(path, verts, faces)


def robot_urdf(name: str, plate_rgb: tuple[float, float, float], plate_obj: Path,
                cue_obj: Path) -> str:
    """URDF of one robot. Base frame = axle midpoint, x forward, y left (to the left wheel)."""
    r, s = WHEEL_RADIUS_M, WHEEL_SPACING_M / 2.0
    chassis_bottom = 0.006 - r  # relative to the axle
    chassis_top = PLATE_HEIGHT_M - 0.0025 - r
    chassis_len = chassis_top - chassis_bottom
    chassis_z = (chassis_top + chassis_bottom) / 2.0
    caster_z = -r + CASTER_LIFT_M + CASTER_RADIUS_M
    caster_x = ROBOT_RADIUS_M - CASTER_RADIUS_M - 0.004
    plate_z = PLATE_HEIGHT_M - r
    rgba = f"{plate_rgb[0]:.4f} {plate_rgb[1]:.4f} {plate_rgb[2]:.4f} 1"
    grey = f"{CHASSIS_RGB[0]} {CHASSIS_RGB[1]} {CHASSIS_RGB[2]} 1"
    ib = BASE_MASS_KG * (3 * ROBOT_RADIUS_M**2 + chassis_len**2) / 12.0
    izb = BASE_MASS_KG * ROBOT_RADIUS_M**2 / 2.0
    iw = WHEEL_MASS_KG * r**2 / 2.0
    iwx = WHEEL_MASS_KG * (3 * r**2 + WHEEL_WIDTH_M**2) / 12.0

    def wheel(side: str, y: float) -> str:
        return f"""
  <link name="{side}_wheel">
    <inertial><origin xyz="0 0 0"/><mass value="{WHEEL_MASS_KG}"/>
      <inertia ixx="{iwx}" iyy="{iw}" izz="{iwx}" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="{r}" length="{WHEEL_WIDTH_M}"/></geometry>
      <material name="black"><color rgba="0.05 0.05 0.05 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="1.5707963 0 0"/>
      <geometry><cylinder radius="{r}" length="{WHEEL_WIDTH_M}"/></geometry></collision>
  </link>
  <joint name="{side}_wheel_joint" type="continuous">
    <parent link="base"/><child link="{side}_wheel"/>
    <origin xyz="0 {y} 0"/><axis xyz="0 1 0"/>
  </joint>"""

    return f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="{BASE_MASS_KG}"/>
      <inertia ixx="{ib}" iyy="{ib}" izz="{izb}" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 {chassis_z}"/>
      <geometry><cylinder radius="{ROBOT_RADIUS_M - 0.001}" length="{chassis_len}"/></geometry>
      <material name="grey"><color rgba="{grey}"/></material></visual>
    <visual><origin xyz="0 0 {plate_z}"/>
      <geometry><mesh filename="{plate_obj}"/></geometry>
      <material name="plate"><color rgba="{rgba}"/></material></visual>
    <visual><origin xyz="0 0 {plate_z + CUE_LIFT_M}"/>
      <geometry><mesh filename="{cue_obj}"/></geometry>
      <material name="cue"><color rgba="{CUE_RGB[0]} {CUE_RGB[1]} {CUE_RGB[2]} 1"/></material>
    </visual>
    <collision><origin xyz="0 0 {chassis_z}"/>
      <geometry><cylinder radius="{ROBOT_RADIUS_M}" length="{chassis_len}"/></geometry></collision>
    <collision><origin xyz="{caster_x} 0 {caster_z}"/>
      <geometry><sphere radius="{CASTER_RADIUS_M}"/></geometry></collision>
    <collision><origin xyz="{-caster_x} 0 {caster_z}"/>
      <geometry><sphere radius="{CASTER_RADIUS_M}"/></geometry></collision>
  </link>{wheel("left", s)}{wheel("right", -s)}
</robot>
"""
