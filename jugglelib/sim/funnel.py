"""Geometry of the funnel end-effector: a cone made of convex pieces (thin boxes).

MuJoCo collides meshes through their convex hulls, so a concave funnel has to be built from convex pieces.
The inner surface here is a regular pyramid of ``N_WEDGES`` planar faces (it approximates the cone); each
face is the inner side of a thin box (a primitive: sphere-box collisions are analytic, about 3 times
cheaper than sphere-mesh). In the funnel frame (origin at the apex, +z the funnel axis, pointing out of
the opening):

- a ball of radius ``BALL_RADIUS`` resting on the faces has its centre on the axis at ``SEAT_HEIGHT``,
  which fixes the face half-angle alpha (angle between the axis and each face):

      SEAT_HEIGHT * sin(alpha) = BALL_RADIUS                                              (1)

- face k has its mid-line along u_k = (sin(alpha) cos(phi_k), sin(alpha) sin(phi_k), cos(alpha)),
  phi_k = 2 pi k / N_WEDGES, and the inward unit normal
  n_k = (-cos(alpha) cos(phi_k), -cos(alpha) sin(phi_k), sin(alpha)); the pyramid's edges lie at azimuth
  phi_k +- pi / N_WEDGES; a point at perpendicular distance rho from the axis on the mid-line is at
  slant distance rho / sin(alpha) from the apex;
- the opening (flat-to-flat, at the rim) is ``OPENING_DIAMETER``; the faces start at ``HOLE_RADIUS``
  from the axis, well inside the ring where a seated ball touches them (rho = BALL_RADIUS cos(alpha)).

Box k lies entirely on the outer side of face plane k, with its inner side on that plane, spanning the
face from the hole to the rim and as wide as the face at the rim. The funnel's interior is the convex
set inside all face planes, so the boxes never reach into it; below the rim each box is wider than its
face, the excess hidden behind its neighbours, which leaves no gaps.

``python -m jugglelib.sim.funnel`` prints the MJCF ``<geom>`` lines that ``assets/wam4/wam4.xml`` holds;
a test checks that the file and this module agree.
"""

from __future__ import annotations

import numpy as np

N_WEDGES = 36  # faces of the pyramid; 36 juggled in the prototype, 12 and 18 did not (mujoco-notes.md)
OPENING_DIAMETER = 0.170  # m, the paper's 170 mm opening (flat-to-flat at the rim)
BALL_RADIUS = 0.0375  # m, 75 mm Russian juggling balls (paper)
SEAT_HEIGHT = 0.048  # m, ball-seat site above the funnel-base origin (wam4-juggling-setup.md chain table)
HOLE_RADIUS = 0.008  # m, the faces stop short of the apex; a seated ball touches them at 23 mm
WALL_THICKNESS = 0.003  # m, thickness of each wedge box (collision only needs the inner face)


def half_angle() -> float:
    """Face half-angle alpha (rad) from equation (1): asin(BALL_RADIUS / SEAT_HEIGHT), about 51.4 degrees."""
    return float(np.arcsin(BALL_RADIUS / SEAT_HEIGHT))


def rim_height() -> float:
    """Height (m) of the rim above the apex: (OPENING_DIAMETER / 2) / tan(alpha)."""
    return OPENING_DIAMETER / 2.0 / np.tan(half_angle())


def inward_normals() -> np.ndarray:
    """Inward unit normals n_k of the N_WEDGES faces, shape (N_WEDGES, 3)."""
    alpha = half_angle()
    phi = 2.0 * np.pi * np.arange(N_WEDGES) / N_WEDGES
    return np.stack(
        [-np.cos(alpha) * np.cos(phi), -np.cos(alpha) * np.sin(phi), np.full_like(phi, np.sin(alpha))],
        axis=-1,
    )


def wedge_vertices() -> np.ndarray:
    """The 4 corners of each face of the pyramid in the funnel frame (m), shape (N_WEDGES, 4, 3).

    Order: inner edge (hole) at azimuths phi_k - pi/n, phi_k + pi/n, then the rim at the same azimuths.
    """
    alpha = half_angle()
    half_width = np.pi / N_WEDGES
    phi = 2.0 * np.pi * np.arange(N_WEDGES) / N_WEDGES
    corners = []
    for rho in (HOLE_RADIUS, OPENING_DIAMETER / 2.0):  # perpendicular distance of the mid-line
        for side in (-1.0, 1.0):
            azimuth = phi + side * half_width
            radius = rho / np.cos(half_width)
            z = np.full_like(phi, rho / np.tan(alpha))
            corners.append(np.stack([radius * np.cos(azimuth), radius * np.sin(azimuth), z], -1))
    return np.stack(corners, axis=1)


def wedge_boxes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes of the wedges in the funnel frame: centres (n, 3) m, axes (n, 3, 3) (rows x, y, z), half-sizes (3,) m.

    Box axes: x along the face's mid-line u_k, y tangential, z the inward normal n_k (thin direction).
    """
    alpha = half_angle()
    phi = 2.0 * np.pi * np.arange(N_WEDGES) / N_WEDGES
    u = np.stack(
        [np.sin(alpha) * np.cos(phi), np.sin(alpha) * np.sin(phi), np.full_like(phi, np.cos(alpha))], -1
    )
    t = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1)
    n = inward_normals()
    s0, s1 = HOLE_RADIUS / np.sin(alpha), OPENING_DIAMETER / 2.0 / np.sin(alpha)  # slant range of the face
    centres = u * (s0 + s1) / 2.0 - n * WALL_THICKNESS / 2.0
    half = np.array(
        [(s1 - s0) / 2.0, OPENING_DIAMETER / 2.0 * np.tan(np.pi / N_WEDGES), WALL_THICKNESS / 2.0]
    )
    return centres, np.stack([u, t, n], axis=1), half


def mjcf_geoms(indent: str = "") -> str:
    """The visual and collision ``<geom>`` lines of the wedges (classes ``funnel_visual``, ``funnel_collision``)."""
    centres, axes, half = wedge_boxes()

    def numbers(values) -> str:
        return " ".join(f"{v + 0.0:.9f}" for v in values)  # + 0.0 turns -0.0 into 0.0

    size = numbers(half)
    lines = {"funnel_visual": [], "funnel_collision": []}
    for k, (c, (x, y, _)) in enumerate(zip(centres, axes, strict=True)):
        pos, xyaxes = numbers(c), numbers((*x, *y))
        for cls, name in (("funnel_visual", ""), ("funnel_collision", f' name="funnel_wedge_{k:02d}"')):
            lines[cls].append(
                f'{indent}<geom class="{cls}"{name} size="{size}" pos="{pos}" xyaxes="{xyaxes}"/>'
            )
    return "\n".join(lines["funnel_visual"] + lines["funnel_collision"])


if __name__ == "__main__":
    print(mjcf_geoms())
