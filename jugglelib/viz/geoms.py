"""The model's geoms as meshcat objects, and their poses by MuJoCo's forward kinematics (pure functions of
the model).

The scene is built **generically from the MuJoCo model's geoms** (:func:`geom_visuals`): every geom of a
visible group becomes a meshcat object under its body's node, with the geom's pose in the body frame and
its colour from the model (the geom's ``rgba`` when set, else its material's, times the mean colour of the
material's texture). Primitives map to meshcat primitives (a capsule is a cylinder with two spheres, a plane
a thin box, an ellipsoid a scaled sphere); meshes are sent as triangle meshes of the compiled model's
vertices and faces. Poses come from MuJoCo's forward kinematics (``mj_kinematics``), never from hand-written
kinematics, so the view is exactly the model the simulation runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from jugglelib import validate
from jugglelib.validate import InputError
from jugglelib.viz.server import mg


class SceneInputError(InputError):
    """Bad input to the view (a pose, path, marker or animation); the message names it and the rule."""


#: Geom groups drawn by default: MuJoCo's own default (0, 1, 2 visible; 3 collision, 4-5 hidden).
DEFAULT_GROUPS: tuple[int, ...] = (0, 1, 2)
#: MuJoCo's internal default geom rgba: a geom with this rgba and a material takes the material's colour.
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
_PLANE_THICKNESS = 0.002  # m, a plane is drawn as a box this thick below its surface


def _name(model: mujoco.MjModel, kind: mujoco.mjtObj, index: int, prefix: str) -> str:
    name = mujoco.mj_id2name(model, kind, index)
    return name if name else f"{prefix}{index}"


def _texture_mean(model: mujoco.MjModel, texture: int) -> np.ndarray:
    """Mean RGB (0..1) of a texture's pixels (its first three channels)."""
    adr, channels = int(model.tex_adr[texture]), int(model.tex_nchannel[texture])
    size = int(model.tex_width[texture] * model.tex_height[texture] * channels)
    pixels = np.asarray(model.tex_data[adr : adr + size], dtype=float).reshape(-1, channels)
    return pixels[:, :3].mean(axis=0) / 255.0 if channels >= 3 else np.repeat(pixels.mean() / 255.0, 3)


def geom_rgba(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """Colour (r, g, b, a in 0..1) MuJoCo draws geom ``geom`` with, without lighting.

    The geom's own rgba wins when it differs from MuJoCo's default (0.5, 0.5, 0.5, 1); otherwise its
    material's rgba, with the RGB multiplied by the mean colour of the material's texture if it has one.
    """
    rgba = np.array(model.geom_rgba[geom], dtype=float)
    material = int(model.geom_matid[geom])
    if material < 0 or not np.array_equal(model.geom_rgba[geom], _DEFAULT_RGBA):
        return rgba
    rgba = np.array(model.mat_rgba[material], dtype=float)
    textures = np.atleast_1d(model.mat_texid[material])
    textures = textures[textures >= 0]
    if textures.size:
        rgba[:3] *= _texture_mean(model, int(textures[0]))
    return rgba


def _transform(position, quaternion) -> np.ndarray:
    """4 x 4 homogeneous transform of a position (m) and a unit quaternion (w, x, y, z)."""
    matrix = np.eye(4)
    rotation = np.empty(9)
    mujoco.mju_quat2Mat(rotation, np.asarray(quaternion, dtype=float))
    matrix[:3, :3] = rotation.reshape(3, 3)
    matrix[:3, 3] = position
    return matrix


# three.js cylinders run along their y axis, MuJoCo's along z: rotate +90 degrees about x.
_Y_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


def _shift(z: float) -> np.ndarray:
    matrix = np.eye(4)
    matrix[2, 3] = z
    return matrix


@dataclass(frozen=True)
class GeomVisual:
    """One drawn geom: its body, name, colour, pose in the body frame and meshcat parts (geometry, local pose)."""

    body: str
    name: str
    rgba: np.ndarray  # (4,)
    local: np.ndarray  # (4, 4) pose of the geom in its body's frame
    parts: tuple[tuple[Any, np.ndarray], ...]  # (meshcat geometry, pose in the geom frame)


def _parts(model: mujoco.MjModel, geom: int) -> tuple[tuple[Any, np.ndarray], ...] | None:
    kind = mujoco.mjtGeom(int(model.geom_type[geom]))
    size = np.array(model.geom_size[geom], dtype=float)
    if kind == mujoco.mjtGeom.mjGEOM_PLANE:
        extent = 4.0 * float(model.stat.extent)  # an infinite plane (size 0) is drawn this wide
        half = np.where(size[:2] > 0, size[:2], extent / 2.0)
        box = mg.Box([2.0 * half[0], 2.0 * half[1], _PLANE_THICKNESS])
        return ((box, _shift(-_PLANE_THICKNESS / 2.0)),)
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return ((mg.Sphere(size[0]), np.eye(4)),)
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return ((mg.Sphere(1.0), np.diag([*size, 1.0])),)
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return ((mg.Box(list(2.0 * size)), np.eye(4)),)
    if kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return ((mg.Cylinder(2.0 * size[1], size[0]), _Y_TO_Z),)
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        radius, half = size[0], size[1]
        return (
            (mg.Cylinder(2.0 * half, radius), _Y_TO_Z),
            (mg.Sphere(radius), _shift(half)),
            (mg.Sphere(radius), _shift(-half)),
        )
    if kind == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = int(model.geom_dataid[geom])
        v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        f0, nf = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        vertices = np.array(model.mesh_vert[v0 : v0 + nv])
        faces = np.array(model.mesh_face[f0 : f0 + nf])
        return ((mg.TriangularMeshGeometry(vertices, faces), np.eye(4)),)
    return None  # height fields, SDFs: not drawn


def geom_visuals(
    model: mujoco.MjModel, groups: tuple[int, ...] = DEFAULT_GROUPS
) -> tuple[tuple[GeomVisual, ...], tuple[str, ...]]:
    """The drawn geoms of ``model`` (those of ``groups`` with alpha > 0) and the names of those skipped.

    Skipped: geoms of a type meshcat cannot show (height field, SDF).
    """
    visuals, skipped = [], []
    for geom in range(model.ngeom):
        if int(model.geom_group[geom]) not in groups:
            continue
        rgba = geom_rgba(model, geom)
        if rgba[3] <= 0:
            continue
        name = _name(model, mujoco.mjtObj.mjOBJ_GEOM, geom, "geom")
        parts = _parts(model, geom)
        if parts is None:
            skipped.append(name)
            continue
        body = _name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[geom]), "body")
        local = _transform(model.geom_pos[geom], model.geom_quat[geom])
        visuals.append(GeomVisual(body, name, rgba, local, parts))
    return tuple(visuals), tuple(skipped)


# --------------------------------------------------------------------------------------------------
# Forward kinematics through MuJoCo
# --------------------------------------------------------------------------------------------------


def body_poses(model: mujoco.MjModel, data: mujoco.MjData, qpos) -> np.ndarray:
    """World poses (nbody, 4, 4) of every body at ``qpos`` (nq,), by ``mj_kinematics`` on ``data``."""
    data.qpos[:] = validate.float_array(qpos, "qpos", shape=(model.nq,), error=SceneInputError)
    mujoco.mj_kinematics(model, data)
    poses = np.zeros((model.nbody, 4, 4))
    poses[:, :3, :3] = data.xmat.reshape(-1, 3, 3)
    poses[:, :3, 3] = data.xpos
    poses[:, 3, 3] = 1.0
    return poses


def joint_qpos_addresses(model: mujoco.MjModel, joints) -> np.ndarray:
    """qpos addresses of the named (hinge or slide) joints, in the order given."""
    addresses = []
    for joint in joints:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        if j < 0:
            raise SceneInputError(f"model has no joint named {joint!r}")
        addresses.append(int(model.jnt_qposadr[j]))
    return np.array(addresses, dtype=np.intp)


def site_path(model: mujoco.MjModel, joints, q, site: str = "ball_seat", qpos0=None) -> np.ndarray:
    """World positions (n, 3) of ``site`` with the named joints at each row of ``q`` (n, len(joints)) rad.

    The other coordinates stay at ``qpos0`` (default: the model's). Forward kinematics by ``mj_kinematics``.
    """
    addresses = joint_qpos_addresses(model, joints)
    q = validate.float_array(np.atleast_2d(q), "q", shape=(None, len(addresses)), error=SceneInputError)
    s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    if s < 0:
        raise SceneInputError(f"model has no site named {site!r}")
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0 if qpos0 is None else qpos0
    out = np.empty((len(q), 3))
    for i, row in enumerate(q):
        data.qpos[addresses] = row
        mujoco.mj_kinematics(model, data)
        out[i] = data.site_xpos[s]
    return out


def _hex(rgba: np.ndarray) -> int:
    r, g, b = (np.clip(np.asarray(rgba[:3], dtype=float), 0.0, 1.0) * 255.0 + 0.5).astype(int)
    return int(r) << 16 | int(g) << 8 | int(b)


def _material(rgba: np.ndarray) -> mg.MeshPhongMaterial:
    alpha = float(rgba[3])
    return mg.MeshPhongMaterial(color=_hex(rgba), opacity=alpha, transparent=alpha < 1.0)
