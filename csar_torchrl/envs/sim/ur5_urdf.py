"""The UR5 + suction cup URDF, written from UR5's published DH parameters.

Standard DH (Universal Robots' own table): ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
URDF link ``i`` is DH frame ``i-1`` rotated by ``theta_i``, so joint ``i+1`` sits at
``xyz = (a_i, 0, d_i)``, ``rpy = (alpha_i, 0, 0)`` in link ``i``. Links are simple cylinders
along those segments. After the flange (DH frame 6) a suction cup tool is fixed along the flange
z axis; its ``tool_tip`` link is the suction point (the cup rim plane).

The generated file ships as ``assets/ur5_suction.urdf``; :func:`write_urdf` regenerates it
(``python -m csar_torchrl.envs.sim.ur5_urdf``) and a test checks the two agree.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = [
    "DH_A",
    "DH_D",
    "DH_ALPHA",
    "LINK_MASSES",
    "CUP_LENGTH",
    "CUP_RADIUS",
    "URDF_PATH",
    "dh_forward_kinematics",
    "urdf_text",
    "write_urdf",
]

DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASSES = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)
BASE_MASS = 4.0
JOINT_NAMES = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)
JOINT_LIMITS = ((-2 * math.pi, 2 * math.pi),) * 2 + ((-math.pi, math.pi),) + (
    (-2 * math.pi, 2 * math.pi),) * 3
JOINT_EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
JOINT_VELOCITY = (3.15,) * 6
LINK_RADII = (0.06, 0.054, 0.045, 0.04, 0.04, 0.035)
STEM_LENGTH = 0.05
CUP_HEIGHT = 0.02
CUP_LENGTH = STEM_LENGTH + CUP_HEIGHT  # flange -> cup rim
CUP_RADIUS = 0.012
URDF_PATH = Path(__file__).with_name("assets") / "ur5_suction.urdf"


def dh_forward_kinematics(q, *, with_tool: bool = True) -> np.ndarray:
    """4x4 base -> flange (or -> cup rim with ``with_tool``) transform for joints ``q``."""
    t = np.eye(4)
    for theta, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        t = t @ np.array(
            [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
             [0, sa, ca, d], [0, 0, 0, 1]]
        )
    if with_tool:
        tool = np.eye(4)
        tool[2, 3] = CUP_LENGTH
        t = t @ tool
    return t


def _inertia(mass: float, radius: float, length: float) -> str:
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    izz = mass * radius**2 / 2.0
    return (f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{ixx:.6g}" iyz="0" '
            f'izz="{izz:.6g}"/>')


def _segment(a: float, d: float, radius: float, rgba: str) -> str:
    """Visual + collision cylinder from the link origin to (a, 0, d)."""
    length = math.hypot(a, d)
    if length < 1e-9:
        return ""
    pitch = math.pi / 2 if abs(a) > abs(d) else 0.0
    mid = f"{a / 2:.6g} 0 {d / 2:.6g}"
    geom = f'<geometry><cylinder radius="{radius}" length="{length:.6g}"/></geometry>'
    origin = f'<origin xyz="{mid}" rpy="0 {pitch:.6g} 0"/>'
    return (
        f"    <visual>{origin}{geom}<material name=\"m{rgba}\"><color rgba=\"{rgba}\"/>"
        f"</material></visual>\n    <collision>{origin}{geom}</collision>\n"
    )


def urdf_text() -> str:
    """The URDF document (deterministic text)."""
    grey, blue = "0.7 0.7 0.7 1", "0.3 0.45 0.7 1"
    parts = ['<?xml version="1.0"?>', '<robot name="ur5_suction">']
    parts.append(
        '  <link name="base_link">\n'
        f'    <inertial><mass value="{BASE_MASS}"/><origin xyz="0 0 0.03"/>'
        f"{_inertia(BASE_MASS, 0.075, 0.06)}</inertial>\n"
        f'    <visual><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.075" length="0.06"/>'
        f'</geometry><material name="mbase"><color rgba="{grey}"/></material></visual>\n'
        "  </link>"
    )
    parent = "base_link"
    origin = (0.0, 0.0, 0.0)  # xyz of joint 1 in base_link; rpy below
    rpy = 0.0
    for k in range(6):
        name = f"link{k + 1}"
        a, d, alpha = DH_A[k], DH_D[k], DH_ALPHA[k]
        length = max(math.hypot(a, d), 0.02)
        lo, hi = JOINT_LIMITS[k]
        parts.append(
            f'  <joint name="{JOINT_NAMES[k]}" type="revolute">\n'
            f'    <parent link="{parent}"/><child link="{name}"/>\n'
            f'    <origin xyz="{origin[0]:.6g} {origin[1]:.6g} {origin[2]:.6g}" '
            f'rpy="{rpy:.6g} 0 0"/>\n'
            '    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{lo:.6g}" upper="{hi:.6g}" effort="{JOINT_EFFORT[k]}" '
            f'velocity="{JOINT_VELOCITY[k]}"/>\n'
            '    <dynamics damping="0.0" friction="0.0"/>\n'
            "  </joint>"
        )
        com = f"{a / 2:.6g} 0 {d / 2:.6g}"
        parts.append(
            f'  <link name="{name}">\n'
            f'    <inertial><mass value="{LINK_MASSES[k]}"/><origin xyz="{com}"/>'
            f"{_inertia(LINK_MASSES[k], LINK_RADII[k], length)}</inertial>\n"
            + _segment(a, d, LINK_RADII[k] * 0.8, blue if k % 2 else grey)
            + "  </link>"
        )
        parent = name
        origin = (a, 0.0, d)
        rpy = alpha
    # Flange (DH frame 6) -> suction tool: stem + cup, tip at the rim plane.
    parts.append(
        '  <joint name="flange_joint" type="fixed">\n'
        f'    <parent link="link6"/><child link="suction_cup"/>\n'
        f'    <origin xyz="{origin[0]:.6g} {origin[1]:.6g} {origin[2]:.6g}" rpy="0 0 0"/>\n'
        "  </joint>"
    )
    stem = f'<geometry><cylinder radius="0.008" length="{STEM_LENGTH}"/></geometry>'
    cup = f'<geometry><cylinder radius="{CUP_RADIUS}" length="{CUP_HEIGHT}"/></geometry>'
    stem_o = f'<origin xyz="0 0 {STEM_LENGTH / 2:.6g}"/>'
    cup_o = f'<origin xyz="0 0 {STEM_LENGTH + CUP_HEIGHT / 2:.6g}"/>'
    parts.append(
        '  <link name="suction_cup">\n'
        '    <inertial><mass value="0.1"/><origin xyz="0 0 0.035"/>'
        f"{_inertia(0.1, 0.01, CUP_LENGTH)}</inertial>\n"
        f'    <visual>{stem_o}{stem}<material name="mstem"><color rgba="{grey}"/></material>'
        "</visual>\n"
        f'    <visual>{cup_o}{cup}<material name="mcup"><color rgba="0.1 0.1 0.1 1"/>'
        "</material></visual>\n"
        f"    <collision>{cup_o}{cup}</collision>\n"
        "  </link>"
    )
    parts.append(
        '  <joint name="tool_tip_joint" type="fixed">\n'
        '    <parent link="suction_cup"/><child link="tool_tip"/>\n'
        f'    <origin xyz="0 0 {CUP_LENGTH:.6g}" rpy="0 0 0"/>\n'
        "  </joint>"
    )
    parts.append(
        '  <link name="tool_tip">\n'
        '    <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" '
        'iyz="0" izz="1e-7"/></inertial>\n'
        "  </link>"
    )
    parts.append("</robot>\n")
    return "\n".join(parts)


def write_urdf(path: str | Path = URDF_PATH) -> Path:
    """Write :func:`urdf_text` to ``path`` (default: the shipped asset)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_text())
    return path


if __name__ == "__main__":
    print(write_urdf())
