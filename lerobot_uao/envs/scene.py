"""Build the `aloha_uao` MuJoCo model with `MjSpec`: gym-aloha's scene plus the UAO and distractors.

Everything added here is visual only (mocap bodies, `contype=conaffinity=0`, no degrees of freedom),
so with the sphere absent *or present* the physics is that of gym-aloha's model for the same actions.
Visibility is controlled per render through geom groups, not by editing the model:

* group 3: the UAO sphere (shown to a chosen subset of cameras),
* group 4: Hard-mode distractor objects (shown only in Hard mode).

MuJoCo's default `mjvOption` hides groups 3-5, so a plain render of this model looks like gym-aloha's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from lerobot_uao.envs.assets import aloha_assets_dir
from lerobot_uao.envs.tasks import get_task

SPHERE_GROUP = 3
DISTRACTOR_GROUP = 4
SPHERE_BODY = "uao"
SPHERE_GEOM = "uao_sphere"
SPHERE_MESH = "uao_sphere_mesh"
SPHERE_TEXTURE = "uao_texture"
SPHERE_MATERIAL = "uao_material"
TABLE_MATERIAL = "hard_table_checker"
CAMERAS = ("top", "left_wrist", "right_wrist")

# Distractor shapes for Hard mode: irrelevant everyday-sized objects (half-sizes in m).
DISTRACTOR_SHAPES: tuple[tuple[mujoco.mjtGeom, tuple[float, float, float]], ...] = (
    (mujoco.mjtGeom.mjGEOM_BOX, (0.025, 0.015, 0.02)),
    (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.02, 0.03, 0.0)),
    (mujoco.mjtGeom.mjGEOM_CAPSULE, (0.012, 0.03, 0.0)),
    (mujoco.mjtGeom.mjGEOM_ELLIPSOID, (0.03, 0.02, 0.015)),
)


def uv_sphere(n_lat: int = 24, n_lon: int = 48) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A unit UV sphere with an equirectangular texture mapping.

    Texture convention (documented in the README): texel row 0 is the north pole (+z of the sphere's
    frame), the last row the south pole; column 0 is longitude 0 (+x) and longitude grows about +z,
    so a cyclic shift of the texture's columns is a rotation of the sphere about its axis.

    Vertices are unique (closed, watertight mesh); the seam and the poles get their own texture
    coordinates through per-face texcoord indices, as in an OBJ file.

    Returns:
        vertices (V, 3), faces (F, 3) vertex indices (counter-clockwise seen from outside),
        texcoords (K, 2) in [0, 1], face_texcoords (F, 3) indices into texcoords.
    """
    theta = np.linspace(0.0, np.pi, n_lat + 1)  # polar angle from +z, ring i
    phi = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)  # longitude, column j (j = n_lon is the seam copy)

    verts = [np.array([0.0, 0.0, 1.0])]
    for i in range(1, n_lat):
        for j in range(n_lon):
            st = np.sin(theta[i])
            verts.append(np.array([st * np.cos(phi[j]), st * np.sin(phi[j]), np.cos(theta[i])]))
    verts.append(np.array([0.0, 0.0, -1.0]))
    south = len(verts) - 1

    def vid(i: int, j: int) -> int:
        if i == 0:
            return 0
        if i == n_lat:
            return south
        return 1 + (i - 1) * n_lon + (j % n_lon)

    # Texcoords on the full (n_lat+1) x (n_lon+1) grid: u = phi / 2pi, v = theta / pi. MuJoCo samples
    # texture row 0 at v = 0 (checked by tests/envs/test_aloha_uao.py::test_texture_north_pole_faces_up).
    uu, vv = np.meshgrid(phi / (2 * np.pi), theta / np.pi)
    texcoords = np.stack([uu.ravel(), vv.ravel()], axis=1)

    def tid(i: int, j: int) -> int:
        return i * (n_lon + 1) + j

    faces, face_tex = [], []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = (i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)
            # Outward (counter-clockwise from outside) with longitude growing about +z.
            if i != 0:
                faces.append([vid(*a), vid(*c), vid(*b)])
                face_tex.append([tid(*a), tid(*c), tid(*b)])
            if i != n_lat - 1:
                faces.append([vid(*b), vid(*c), vid(*d)])
                face_tex.append([tid(*b), tid(*c), tid(*d)])
    return np.array(verts), np.array(faces), texcoords, np.array(face_tex)


def equirect_texel(directions: np.ndarray, texture_hw: tuple[int, int]) -> np.ndarray:
    """The texel `uv_sphere`'s mapping shows in each direction of the sphere's frame.

    Polar angle θ from +z selects the row, floor(θ / π · H), and longitude φ = atan2(y, x) in [0, 2π)
    (counter-clockwise about +z from +x) selects the column, floor(φ / 2π · W); both are clamped to the
    texture and the column wraps. At the poles every column meets; the column is then that of φ = 0.

    Args:
        directions: (..., 3) vectors in the sphere's frame (any length > 0).
        texture_hw: The texture's (H, W).

    Returns:
        (..., 2) int64 (row, column).
    """
    d = np.asarray(directions, dtype=np.float64)
    h, w = int(texture_hw[0]), int(texture_hw[1])
    norm = np.linalg.norm(d, axis=-1)
    theta = np.arccos(np.clip(d[..., 2] / norm, -1.0, 1.0))
    phi = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2.0 * np.pi)
    # A hair above the exact value: a direction on a texel boundary (a mesh vertex on a ring whose
    # angle is a multiple of the texel size) falls on the same side whatever the rounding of arccos.
    row = np.clip(np.floor(theta / np.pi * h + 1e-9), 0, h - 1).astype(np.int64)
    col = np.mod(np.floor(phi / (2.0 * np.pi) * w + 1e-9), w).astype(np.int64)
    return np.stack([row, col], axis=-1)


@dataclass(frozen=True)
class SceneIds:
    """Ids of the elements the env drives at run time (resolved once after compiling)."""

    sphere_body: int
    sphere_mocap: int
    sphere_geom: int
    sphere_mesh: int
    sphere_texture: int
    table_geom: int
    table_material: int
    object_geoms: tuple[int, ...]
    distractor_geoms: tuple[int, ...]
    distractor_mocaps: tuple[int, ...]
    left_finger_bodies: tuple[int, int]
    right_finger_bodies: tuple[int, int]


def build_spec(
    task: str,
    *,
    texture_hw: tuple[int, int] = (128, 128),
    radius_m: float = 0.03,
    offscreen_hw: tuple[int, int] = (480, 640),
    assets_dir: Path | None = None,
) -> mujoco.MjSpec:
    """Parse the task's gym-aloha scene and add the UAO sphere, its texture and Hard-mode distractors.

    Args:
        task: A task name from `lerobot_uao.envs.tasks.TASKS`.
        texture_hw: Texture size (height, width) in texels.
        radius_m: Radius the sphere mesh is built at; the env rescales it at run time.
        offscreen_hw: Largest (height, width) that will be rendered (sizes the offscreen buffer).
        assets_dir: gym-aloha's `assets` folder (default: the installed package's).
    """
    spec_task = get_task(task)
    assets = assets_dir or aloha_assets_dir()
    spec = mujoco.MjSpec.from_file(str(assets / spec_task.xml_file))
    # Freeze the scene statistics of the original model: the hidden UAO/distractors would otherwise
    # grow `stat.extent`, which sets znear/zfar and the shadow-map frustum, and change the pixels.
    original = spec.copy().compile()
    spec.stat.extent = float(original.stat.extent)
    spec.stat.center = original.stat.center.tolist()
    spec.stat.meansize = float(original.stat.meansize)
    spec.stat.meanmass = float(original.stat.meanmass)
    spec.stat.meaninertia = float(original.stat.meaninertia)
    spec.visual.global_.offheight = max(int(offscreen_hw[0]), spec.visual.global_.offheight)
    spec.visual.global_.offwidth = max(int(offscreen_hw[1]), spec.visual.global_.offwidth)

    h, w = texture_hw
    spec.add_texture(
        name=SPHERE_TEXTURE,
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        width=w,
        height=h,
        nchannel=3,
        rgb1=[0.5, 0.5, 0.5],
        rgb2=[0.5, 0.5, 0.5],
    )
    mat = spec.add_material(name=SPHERE_MATERIAL, rgba=[1, 1, 1, 1], specular=0.2, shininess=0.1)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = SPHERE_TEXTURE

    verts, faces, tex, face_tex = uv_sphere()
    spec.add_mesh(
        name=SPHERE_MESH,
        uservert=(verts * radius_m).ravel().tolist(),
        userface=faces.ravel().tolist(),
        usertexcoord=tex.ravel().tolist(),
        userfacetexcoord=face_tex.ravel().tolist(),
    )
    body = spec.worldbody.add_body(name=SPHERE_BODY, mocap=True, pos=[0.0, 0.6, -1.0])
    body.add_geom(
        name=SPHERE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=SPHERE_MESH,
        material=SPHERE_MATERIAL,
        group=SPHERE_GROUP,
        contype=0,
        conaffinity=0,
        mass=0.0,
        density=0.0,
    )

    # Hard mode: a checker material the table can switch to, and distractor objects.
    spec.add_texture(
        name="hard_table_checker_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=256,
        height=256,
        rgb1=[0.35, 0.3, 0.25],
        rgb2=[0.25, 0.2, 0.15],
    )
    checker = spec.add_material(name=TABLE_MATERIAL, texrepeat=[6, 6], texuniform=True)
    checker.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "hard_table_checker_tex"
    for k, (gtype, size) in enumerate(DISTRACTOR_SHAPES):
        dbody = spec.worldbody.add_body(name=f"distractor_{k}", mocap=True, pos=[0.0, 0.6, -1.0 - 0.1 * k])
        dbody.add_geom(
            name=f"distractor_{k}",
            type=gtype,
            size=list(size),
            group=DISTRACTOR_GROUP,
            contype=0,
            conaffinity=0,
            mass=0.0,
            density=0.0,
            rgba=[0.5, 0.5, 0.5, 1.0],
        )
    return spec


def resolve_ids(model: mujoco.MjModel, task: str) -> SceneIds:
    """Look up, once, the ids the env needs at run time."""

    def oid(kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise KeyError(f"{name!r} is not in the model")
        return i

    body = mujoco.mjtObj.mjOBJ_BODY
    geom = mujoco.mjtObj.mjOBJ_GEOM
    sphere_body = oid(body, SPHERE_BODY)
    n_distractors = len(DISTRACTOR_SHAPES)
    return SceneIds(
        sphere_body=sphere_body,
        sphere_mocap=int(model.body_mocapid[sphere_body]),
        sphere_geom=oid(geom, SPHERE_GEOM),
        sphere_mesh=oid(mujoco.mjtObj.mjOBJ_MESH, SPHERE_MESH),
        sphere_texture=oid(mujoco.mjtObj.mjOBJ_TEXTURE, SPHERE_TEXTURE),
        table_geom=oid(geom, "table"),
        table_material=oid(mujoco.mjtObj.mjOBJ_MATERIAL, TABLE_MATERIAL),
        object_geoms=tuple(oid(geom, g) for g in get_task(task).object_geoms),
        distractor_geoms=tuple(oid(geom, f"distractor_{k}") for k in range(n_distractors)),
        distractor_mocaps=tuple(
            int(model.body_mocapid[oid(body, f"distractor_{k}")]) for k in range(n_distractors)
        ),
        left_finger_bodies=(
            oid(body, "vx300s_left/left_finger_link"),
            oid(body, "vx300s_left/right_finger_link"),
        ),
        right_finger_bodies=(
            oid(body, "vx300s_right/left_finger_link"),
            oid(body, "vx300s_right/right_finger_link"),
        ),
    )
