"""The UAV's visual mesh: a delta wing with a fuselage ridge and a tail fin, built with trimesh.

Units are km, +x is the nose (the heading), +z is up, the origin is the UAV body's centre. The
aircraft is drawn far larger than life (``LENGTH_KM`` nose to tail) so that its heading reads at
arena scale; it is a visual geom only, above the ray plane, and never seen by a lidar.

Regenerate ``assets/uav_wing.obj`` (read by :mod:`uavmj.sim.world`) with::

    python -m uavmj.render.mesh
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from uavmj.assets import path as asset_path

__all__ = ["LENGTH_KM", "SPAN_KM", "build_uav_mesh", "write_uav_mesh"]

#: Nose to tail, km.
LENGTH_KM = 4.5
#: Wingtip to wingtip, km.
SPAN_KM = 3.9

FILE_NAME = "uav_wing.obj"


def _extrude(polygon: np.ndarray, triangles: list[tuple[int, int, int]], z0: float, z1: float):
    """A closed prism over a counter-clockwise polygon ``(n, 2)`` with a given triangulation."""
    import trimesh  # trimesh: slow to import, only needed to regenerate the asset

    n = len(polygon)
    vertices = np.vstack(
        [np.column_stack([polygon, np.full(n, z0)]), np.column_stack([polygon, np.full(n, z1)])]
    )
    faces = [(a + n, b + n, c + n) for a, b, c in triangles]  # top, counter-clockwise from +z
    faces += [(a, c, b) for a, b, c in triangles]  # bottom, reversed
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]  # sides, outward for a CCW polygon
    return trimesh.Trimesh(vertices=vertices, faces=np.array(faces), process=True)


def build_uav_mesh():
    """The aircraft as one ``trimesh.Trimesh`` (three closed shells: wing, fuselage, fin)."""
    import trimesh  # trimesh: slow to import, only needed to regenerate the asset

    half_l, half_s = LENGTH_KM / 2, SPAN_KM / 2
    nose = (half_l, 0.0)
    tip_left = (-half_l * 0.78, half_s)
    notch = (-half_l * 0.42, 0.0)
    tip_right = (-half_l * 0.78, -half_s)
    wing = _extrude(
        np.array([nose, tip_left, notch, tip_right]), [(0, 1, 2), (0, 2, 3)], -0.05, 0.05
    )
    fuselage = trimesh.convex.convex_hull(
        np.array(
            [
                [half_l * 1.06, 0.0, 0.0],
                [-half_l * 0.6, 0.12 * half_l, 0.05],
                [-half_l * 0.6, -0.12 * half_l, 0.05],
                [-half_l * 0.6, 0.0, 0.18 * half_l],
                [-half_l * 0.6, 0.0, -0.05 * half_l],
                [half_l * 0.1, 0.0, 0.13 * half_l],
            ]
        )
    )
    fin = trimesh.convex.convex_hull(
        np.array(
            [[-half_l * 0.15, y, 0.05] for y in (-0.04, 0.04)]
            + [[-half_l * 0.62, y, z] for y in (-0.04, 0.04) for z in (0.05, 0.4 * half_l)]
        )
    )
    mesh = trimesh.util.concatenate([wing, fuselage, fin])
    mesh.fix_normals(multibody=True)
    return mesh


def write_uav_mesh(path: str | Path) -> Path:
    """Write the mesh as Wavefront OBJ (vertices and triangles only) to ``path``."""
    mesh = build_uav_mesh()
    path = Path(path)
    lines = [
        "# uavmj UAV visual: delta wing, km, +x nose, +z up; made by uavmj.render.mesh",
        f"# length {LENGTH_KM} km, span {SPAN_KM} km",
    ]
    lines += [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="write the UAV visual mesh (OBJ)")
    parser.add_argument("--out", default=str(asset_path(FILE_NAME)), help="output .obj path")
    args = parser.parse_args(argv)
    out = write_uav_mesh(args.out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
