"""Peg and hole geometry, and the Panda URDFs that carry them.

The peg and the hole are extra links of a generated copy of pybullet_data's ``franka_panda/panda.urdf``,
fixed to ``panda_grasptarget``: part of the arm's multibody, so no soft constraint sits between the
end-effector and the tool (no grasping, as in the paper). In the generated copy the two finger joints
are made fixed (closed): the task never opens them, and 7 DoF instead of 9 keep the Jacobian and mass
matrix the arm's own.

Shapes: a round peg (a true cylinder collision primitive) and a hole whose wall is a ring of
``n_wall_segments`` boxes with their inner faces tangent to the circle of radius
``peg_radius + clearance / 2``: the clearance is the diameter difference measured across the flats
(the polygon's corners add ``r_in * (1 / cos(pi / n) - 1)``, 0.06 mm at 32 segments, in the corners only).
Round because the task is then symmetric about the peg axis: no roll alignment is needed, and the goal
(two points on the peg axis) is exactly what success depends on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import re
import tempfile
from pathlib import Path

import pybullet_data

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"

# Link indices in the generated URDF (pybullet numbers links by their parent joint's index).
ARM_JOINTS = tuple(range(7))
EE_LINK = 11  # panda_grasptarget, 0.105 m past the hand
TOOL_LINK = 12  # the peg or the hole


@dataclasses.dataclass(frozen=True)
class PegHoleGeometry:
    """Sizes in metres. The hole frame has its origin at the centre of the hole's inner bottom face and
    its z axis along the hole axis, out of the opening. The peg frame has its origin on the peg axis at
    the end-effector and z along the axis; the tip is at ``z = peg_length_m``."""

    clearance_mm: float
    peg_radius_m: float = 0.012
    peg_length_m: float = 0.09
    hole_depth_m: float = 0.04
    wall_thickness_m: float = 0.008
    bottom_thickness_m: float = 0.01
    n_wall_segments: int = 32
    peg_mass_kg: float = 0.1
    hole_mass_kg: float = 0.2

    @property
    def hole_inner_radius_m(self) -> float:
        return self.peg_radius_m + self.clearance_mm / 2000.0


def peg_urdf(geometry: PegHoleGeometry, offset_xy_m: tuple[float, float] = (0.0, 0.0)) -> Path:
    """Path of a Panda URDF with the peg fixed to its end-effector, ``offset_xy_m`` off its axis."""
    ox, oy = offset_xy_m
    g = geometry
    link = f"""
  <link name="peg">{_cylinder_inertial(g.peg_mass_kg, g.peg_radius_m, g.peg_length_m)}
    <visual>
      <origin xyz="0 0 {g.peg_length_m / 2:.6f}"/>
      <geometry><cylinder radius="{g.peg_radius_m:.6f}" length="{g.peg_length_m:.6f}"/></geometry>
      <material name="peg_orange"><color rgba="0.95 0.55 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 {g.peg_length_m / 2:.6f}"/>
      <geometry><cylinder radius="{g.peg_radius_m:.6f}" length="{g.peg_length_m:.6f}"/></geometry>
    </collision>
  </link>
  <joint name="peg_joint" type="fixed">
    <parent link="panda_grasptarget"/>
    <child link="peg"/>
    <origin xyz="{ox:.6f} {oy:.6f} 0"/>
  </joint>
"""
    return _write_urdf("peg", link)


@dataclasses.dataclass(frozen=True)
class HoleShape:
    """One solid of the hole, in the hole link's frame: a ``cylinder`` (size = radius, length) or a ``box``
    (size = x, y, z), centred at ``xyz``, turned by ``yaw`` about z."""

    kind: str
    xyz: tuple[float, float, float]
    yaw: float
    size: tuple[float, ...]


def hole_shapes(geometry: PegHoleGeometry) -> list[HoleShape]:
    """The hole as solids: a bottom disc (z from 0 to the bottom thickness) and a ring of wall boxes above it.
    The simulation's URDF and the 3D replay are built from this one list."""
    g = geometry
    r_in = g.hole_inner_radius_m
    t = g.wall_thickness_m
    n = g.n_wall_segments
    # Tangential length that closes the ring at its outer radius; inner ends overlap (same link: harmless).
    seg_len = 2.0 * (r_in + t) * math.tan(math.pi / n)
    z_wall = g.bottom_thickness_m + g.hole_depth_m / 2
    r_out = r_in + t
    shapes = [HoleShape("cylinder", (0.0, 0.0, g.bottom_thickness_m / 2), 0.0, (r_out, g.bottom_thickness_m))]
    for i in range(n):
        a = 2.0 * math.pi * i / n
        rc = r_in + t / 2
        shapes.append(HoleShape("box", (rc * math.cos(a), rc * math.sin(a), z_wall), a, (t, seg_len, g.hole_depth_m)))
    return shapes


def hole_urdf(geometry: PegHoleGeometry) -> Path:
    """Path of a Panda URDF with the hole fixed to its end-effector, opening along the end-effector z."""
    g = geometry
    r_out = g.hole_inner_radius_m + g.wall_thickness_m
    shapes = []
    for sh in hole_shapes(g):
        x, y, z = sh.xyz
        if sh.kind == "cylinder":
            shapes.append((f'<origin xyz="{x:.7f} {y:.7f} {z:.6f}"/>', f'<cylinder radius="{sh.size[0]:.6f}" length="{sh.size[1]:.6f}"/>'))
        else:
            shapes.append((f'<origin xyz="{x:.7f} {y:.7f} {z:.6f}" rpy="0 0 {sh.yaw:.7f}"/>',
                           f'<box size="{sh.size[0]:.6f} {sh.size[1]:.6f} {sh.size[2]:.6f}"/>'))
    body = "".join(
        f"""
    <visual>{origin}<geometry>{geom}</geometry><material name="hole_blue"><color rgba="0.2 0.4 0.9 1"/></material></visual>
    <collision>{origin}<geometry>{geom}</geometry></collision>"""
        for origin, geom in shapes
    )
    height = g.bottom_thickness_m + g.hole_depth_m
    link = f"""
  <link name="hole">{_cylinder_inertial(g.hole_mass_kg, r_out, height)}{body}
  </link>
  <joint name="hole_joint" type="fixed">
    <parent link="panda_grasptarget"/>
    <child link="hole"/>
    <origin xyz="0 0 0"/>
  </joint>
"""
    return _write_urdf("hole", link)


def _cylinder_inertial(mass: float, radius: float, length: float) -> str:
    """URDF inertial block of a solid cylinder along z from 0 to ``length``."""
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    izz = 0.5 * mass * radius**2
    return f"""
    <inertial>
      <origin xyz="0 0 {length / 2:.6f}"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx:.3e}" ixy="0" ixz="0" iyy="{ixx:.3e}" iyz="0" izz="{izz:.3e}"/>
    </inertial>"""


def _panda_base_text() -> str:
    text = PANDA_URDF.read_text()
    mesh_dir = PANDA_URDF.parent.as_posix()
    # The meshes are named package://meshes/...: make them absolute, since the copy lives elsewhere.
    text = text.replace("package://meshes/", f"{mesh_dir}/meshes/")
    # Close and fix the fingers (see module docstring).
    text = re.sub(
        r'<joint name="(panda_finger_joint[12])" type="prismatic">',
        r'<joint name="\1" type="fixed">',
        text,
    )
    text = re.sub(r'\s*<mimic joint="panda_finger_joint1"/>', "", text)
    return text


def _write_urdf(kind: str, extra_links: str) -> Path:
    """Write the URDF to a content-addressed file (safe for many processes; written once)."""
    text = _panda_base_text().replace("</robot>", extra_links + "</robot>")
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    cache = Path(os.environ.get("DUALARM_URDF_CACHE", Path(tempfile.gettempdir()) / f"dualarm-urdf-{os.getuid()}"))
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"panda_{kind}_{digest}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)  # atomic: a concurrent reader sees the old name or the whole file
    return path
