"""Write the URDF of a spatial serial chain of n revolute joints, hanging from the ceiling (servocon's size study).

    python examples/robots/chain.py 12 > chain12.urdf

Link i hangs 0.25 m below link i - 1 with a small sideways offset; the joint axes cycle through z, y, x and
two unaligned directions; every origin has an rpy rotation and every link a centre of mass off its axis with
products of inertia (seeded, so each n gives the same file).  No symmetry makes the kinematics simpler than
a general spatial chain's.  benchmarks/urdf_size.py times the whole pipeline on these chains and
tests/test_urdf.py checks them against Pinocchio.
"""

from __future__ import annotations

import sys

import numpy as np

AXES = ("0 0 1", "0 1 0", "1 0 0", "0 0.6 0.8", "0.8 0 0.6")


def chain_urdf(n: int) -> str:
    """The URDF text of the chain with joints j1 ... jn, links l1 ... ln and the fixed frame tool0."""
    rng = np.random.default_rng(n)
    lines = ['<?xml version="1.0"?>', f'<robot name="chain{n}">', '  <link name="base"/>']
    for i in range(1, n + 1):
        mass = 1.0 - 0.05 * i
        ixx, iyy, izz = 0.01 * mass * (2 + rng.random(3))
        ixy, ixz, iyz = 0.0005 * (rng.random(3) - 0.5)
        x, y, z = rng.uniform(-0.05, 0.05, 3) + (0.0, 0.0, -0.12)
        lines.append(
            f'  <link name="l{i}"><inertial><origin xyz="{x:.4f} {y:.4f} {z:.4f}" rpy="0.1 0 0.2"/>'
            f'<mass value="{mass:.3f}"/><inertia ixx="{ixx:.6f}" ixy="{ixy:.6f}" ixz="{ixz:.6f}" iyy="{iyy:.6f}" '
            f'iyz="{iyz:.6f}" izz="{izz:.6f}"/></inertial></link>'
        )
    lines.append('  <link name="tool0"/>')
    for i in range(1, n + 1):
        parent = "base" if i == 1 else f"l{i - 1}"
        xyz = "0 0 -0.1" if i == 1 else f"{0.02 * (i % 3):.2f} 0 -0.25"
        rpy = f"{0.1 * ((i % 4) - 1.5):.2f} {0.05 * (i % 3):.2f} 0"
        lines.append(
            f'  <joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{AXES[(i - 1) % len(AXES)]}"/>'
            f'<limit lower="-3.1" upper="3.1" effort="50" velocity="5"/><dynamics damping="0.05"/></joint>'
        )
    lines.append(
        f'  <joint name="tool" type="fixed"><parent link="l{n}"/><child link="tool0"/>'
        '<origin xyz="0 0 -0.2" rpy="0 0 0"/></joint>'
    )
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(chain_urdf(int(sys.argv[1]) if len(sys.argv) > 1 else 6))
