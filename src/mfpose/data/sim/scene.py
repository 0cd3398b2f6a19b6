"""The PyBullet world of the simulated collection: the Panda, the held objects, two environments, the camera.

Frames: the robot frame is PyBullet's world frame (Panda base at the origin, facing +x, z up). The
camera stands in front of the robot looking back at it (a robot presenting an object to its camera);
the "wall" environment puts a textured wall close behind the robot, the "room" environment a far wall,
furniture, another floor and other light. Every object's frame is at its centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
from scipy.spatial.transform import Rotation

from mfpose.geometry import pose_compose, pose_inverse, pose_to_matrix, rotation_error_deg

ASSETS = Path(__file__).parent / "assets"
DEFAULT_BACKGROUNDS = {"wall": ASSETS / "backgrounds" / "wall", "room": ASSETS / "backgrounds" / "room"}
EE_LINK = 11  # panda_grasptarget: between the fingertips, z along the approach direction
ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
HAND_LINKS = (6, 7, 8, 9, 10)  # panda_link7 to the fingers: after the last revolute joint, fixed to the grasp target
REST_POSE = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8)
# IK starts, tried in order: PyBullet's IK is local, and wrist-rolled targets need a start near them.
IK_STARTS = (
    REST_POSE,
    (0.0, 0.0, 0.0, -1.6, 0.0, 1.6, 0.8),
    (0.0, 0.4, 0.0, -1.8, 0.0, 2.2, 0.8),
    (0.0, -0.5, 0.0, -2.5, 0.0, 2.5, 0.8),
    (0.0, 0.2, 0.0, -1.2, 0.0, 1.4, 2.0),
    (0.0, 0.2, 0.0, -1.2, 0.0, 1.4, -0.8),
)
OBJECTS = ("mug", "pitcher", "remote")
ENVIRONMENTS = ("wall", "room")
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def list_photos(folder: Path) -> list[Path]:
    """The photos of a folder (sorted); a folder without any is an error naming it."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: background folder does not exist")
    photos = sorted(f for f in folder.iterdir() if f.suffix.lower() in PHOTO_SUFFIXES)
    if not photos:
        raise FileNotFoundError(f"{folder}: no photos (.jpg, .png, .bmp) to texture the environment with")
    return photos


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: OpenCV intrinsics ``K`` and its pose ``camera_to_robot`` (OpenCV frame in robot frame)."""

    height: int
    width: int
    fov_deg: float  # vertical
    position: tuple[float, float, float]
    target: tuple[float, float, float]

    @property
    def K(self) -> np.ndarray:
        f = 0.5 * self.height / np.tan(np.radians(self.fov_deg) / 2)
        return np.array([[f, 0, self.width / 2], [0, f, self.height / 2], [0, 0, 1.0]])

    @property
    def camera_to_robot(self) -> np.ndarray:
        eye, tgt = np.asarray(self.position, float), np.asarray(self.target, float)
        z = tgt - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image down
        q = Rotation.from_matrix(np.stack([x, y, z], 1)).as_quat()
        return np.concatenate([eye, q])

    def view_matrix(self) -> list[float]:
        return p.computeViewMatrix(self.position, self.target, [0, 0, 1])

    def projection_matrix(self) -> list[float]:
        return p.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, 0.05, 8.0)

    def robot_to_pixels(self, points: np.ndarray) -> np.ndarray:
        """Pixels ``(N, 2)`` of robot-frame points ``(N, 3)``."""
        from mfpose.geometry import project_points

        inv = pose_inverse(self.camera_to_robot)
        pc = pose_compose(
            np.broadcast_to(inv, points.shape[:-1] + (7,)),
            np.concatenate([points, np.tile([0, 0, 0, 1.0], points.shape[:-1] + (1,))], -1),
        )
        return project_points(pc[..., :3], self.K)


def default_camera(height: int, width: int) -> Camera:
    return Camera(height, width, fov_deg=40.0, position=(1.25, 0.0, 0.62), target=(0.45, 0.0, 0.45))


# ----------------------------------------------------------------------------- objects


def _multibody(parts: list[tuple[int, list[float], list[float]]]) -> int:
    """A massless, collision-free body of visual shapes ``(shape, position, quaternion)``; part 0 is the base."""
    base, rest = parts[0], parts[1:]
    return p.createMultiBody(
        baseMass=0,
        baseCollisionShapeIndex=-1,
        baseVisualShapeIndex=base[0],
        basePosition=[0, 0, -5],
        linkMasses=[0] * len(rest),
        linkCollisionShapeIndices=[-1] * len(rest),
        linkVisualShapeIndices=[s for s, _, _ in rest],
        linkPositions=[pos for _, pos, _ in rest],
        linkOrientations=[q for _, _, q in rest],
        linkInertialFramePositions=[[0, 0, 0]] * len(rest),
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(rest),
        linkParentIndices=[0] * len(rest),
        linkJointTypes=[p.JOINT_FIXED] * len(rest),
        linkJointAxis=[[0, 0, 1]] * len(rest),
    )


@dataclass(frozen=True)
class Part:
    """One visual part of a simulated object, placed at ``pos`` / ``q`` (xyzw) in the object's frame:
    ``shape`` ``mesh`` (pybullet_data's ``mesh``), ``box`` (``size`` = half extents) or ``cylinder``
    (``size`` = radius, length; along z). The simulator and the model's evaluation both read these."""

    shape: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    mesh: str = ""


def object_parts(name: str) -> list[Part]:
    """The parts of one of :data:`OBJECTS` (frame at its centre, upright, handle or buttons facing +y / +z)."""
    if name == "mug":  # pybullet_data's mug, 8 cm wide and 10 cm tall, made red; handle towards +y
        return [Part("mesh", (), (0.78, 0.07, 0.07, 1), pos=(0, -0.02, -0.05), mesh="objects/mug.obj")]
    if name == "pitcher":  # blue, 17 cm tall: body, handle on +y, spout on -y
        blue, dark = (0.10, 0.25, 0.80, 1), (0.06, 0.15, 0.55, 1)
        tilt = tuple(Rotation.from_euler("x", 35, degrees=True).as_quat().tolist())
        return [
            Part("cylinder", (0.055, 0.17), blue),
            Part("cylinder", (0.058, 0.015), dark, pos=(0, 0, 0.08)),
            Part("box", (0.012, 0.008, 0.055), dark, pos=(0, 0.085, 0.0)),
            Part("box", (0.012, 0.018, 0.008), dark, pos=(0, 0.068, 0.05)),
            Part("box", (0.012, 0.018, 0.008), dark, pos=(0, 0.068, -0.05)),
            Part("box", (0.022, 0.03, 0.012), blue, pos=(0, -0.07, 0.075), q=tilt),
        ]
    if name == "remote":  # black box 20 x 5.5 x 2.4 cm with white buttons and a red one on top (+z)
        black, white, red = (0.05, 0.05, 0.06, 1), (0.92, 0.92, 0.9, 1), (0.85, 0.1, 0.1, 1)
        parts = [
            Part("box", (0.10, 0.0275, 0.012), black),
            Part("box", (0.007, 0.007, 0.003), red, pos=(0.08, 0, 0.013)),
        ]
        for i in range(5):
            for j in range(3):
                parts.append(
                    Part("box", (0.006, 0.005, 0.003), white, pos=(0.05 - 0.025 * i, -0.016 + 0.016 * j, 0.013))
                )
        return parts
    raise ValueError(f"unknown object {name!r}; choose from {', '.join(OBJECTS)}")


def mesh_file(part: Part) -> Path:
    return Path(pybullet_data.getDataPath()) / part.mesh


def build_object(name: str) -> int:
    """Create one of :data:`OBJECTS` in the simulator from :func:`object_parts`."""
    parts = object_parts(name)
    if parts[0].shape == "mesh":  # one mesh, offset within its body
        part = parts[0]
        shape = p.createVisualShape(
            p.GEOM_MESH, fileName=str(mesh_file(part)), rgbaColor=list(part.rgba), visualFramePosition=list(part.pos)
        )
        return p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, basePosition=[0, 0, -5])
    shapes = []
    for part in parts:
        if part.shape == "box":
            shape = p.createVisualShape(p.GEOM_BOX, halfExtents=list(part.size), rgbaColor=list(part.rgba))
        else:
            shape = p.createVisualShape(
                p.GEOM_CYLINDER, radius=part.size[0], length=part.size[1], rgbaColor=list(part.rgba)
            )
        shapes.append((shape, list(part.pos), list(part.q)))
    return _multibody(shapes)


# The robot presents objects with its gripper pointing down (the nominal target orientation; the grid
# rotates it by up to --rotation-range per axis). Held so, with grasp rotations of 0, the object is
# upright: that is also its pose at the origin O, so labels cluster around the identity rotation,
# far from the w = 0 boundary where a canonical hemisphere would cut them in two.
NOMINAL_EE = Rotation.from_euler("x", 180, degrees=True)
_IN_HAND = NOMINAL_EE.inv()  # the object's rotation in the gripper frame, before the grasp's own
# The origin pose O: a marked spot 0.66 m in front of the robot (thesis §4.1), the object upright.
ORIGIN_POSE = np.array([0.66, 0.0, 0.10, 0.0, 0.0, 0.0, 1.0])

# Grasps from above: the point the fingers hold (object frame, metres) and the object's extra tilt in
# the hand (xyz Euler, degrees). Each grasp hides another part; their rotations differ by 35-45
# degrees so the rounds' object orientations overlap.
GRASPS: dict[str, dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]] = {
    "mug": {
        "rim": ((-0.035, 0.0, 0.05), (0, 0, 0)),
        "rim_tilted": ((0.0, -0.035, 0.05), (35, 0, 0)),
        "handle": ((0.0, 0.065, 0.03), (0, 0, -45)),
    },
    "pitcher": {
        "rim": ((-0.05, 0.0, 0.085), (0, 0, 0)),
        "spout": ((0.0, -0.07, 0.08), (0, 35, 0)),
        "handle": ((0.0, 0.085, 0.03), (0, 0, 45)),
    },
    "remote": {
        "end": ((-0.09, 0.0, 0.012), (0, 0, 0)),
        "middle": ((0.0, 0.0, 0.012), (0, -35, 0)),
        "side": ((0.05, -0.0275, 0.0), (0, 0, 45)),
    },
}


# More training grasps (CollectConfig.training_grasps): a training grasp "g" taken from another side,
# "g@YAW": the fingers hold the point turned YAW degrees about the object's vertical axis, so the object
# sits turned by -YAW in the hand. Kept only if its rotation in the hand is 20+ degrees from test2's.
EXTRA_GRASP_YAWS = (90, -90, 180)  # in this order, every extra grasp of the first 7 is reachable at O
MIN_DEG_FROM_TEST2 = 20.0


def grasp_names(obj: str) -> list[str]:
    """The two training grasps, test2's grasp (third), then the extra training grasps ``g@YAW``."""
    named = list(GRASPS[obj])
    test2 = Rotation.from_quat(grasp_object_in_gripper(obj, named[2])[3:])
    extra = []
    for yaw in EXTRA_GRASP_YAWS:
        for base in named[:2]:
            name = f"{base}@{yaw}"
            rot = Rotation.from_quat(grasp_object_in_gripper(obj, name)[3:])
            if np.degrees((rot.inv() * test2).magnitude()) >= MIN_DEG_FROM_TEST2:
                extra.append(name)
    return named + extra


def grasp_object_in_gripper(obj: str, grasp: str) -> np.ndarray:
    """The nominal pose ``(7,)`` of the object in the gripper (grasp-target) frame (``g@YAW``: see above)."""
    base, _, yaw = grasp.partition("@")
    point, euler = GRASPS[obj][base]
    turn = Rotation.from_euler("z", float(yaw or 0), degrees=True)
    point = turn.apply(point)
    rot = _IN_HAND * Rotation.from_euler("xyz", euler, degrees=True) * turn.inv()
    # The held point sits 5 mm beyond the fingertips' centre, along the approach.
    pos = np.array([0, 0, 0.005]) - rot.apply(point)
    return np.concatenate([pos, rot.as_quat()])


# ----------------------------------------------------------------------------- environments


@dataclass(frozen=True)
class Lighting:
    direction: tuple[float, float, float]
    color: tuple[float, float, float]
    ambient: float
    diffuse: float
    shadow: int


LIGHTING = {
    "wall": Lighting((1.0, 0.3, 2.0), (1.0, 1.0, 1.0), 0.6, 0.45, 0),
    "room": Lighting((-0.6, -1.0, 1.5), (1.0, 0.85, 0.65), 0.45, 0.6, 1),
}


# Training settings beyond the wall (CollectConfig.training_environments): "wall-K" is the wall scene
# turned about the robot's base by WALL_TURNS_DEG[K] (the thesis' "rotate the robot 45 degrees"), its
# light turned with it, re-textured from the same photo pool by its own seed.
WALL_TURNS_DEG = {2: 45.0, 3: -45.0, 4: 90.0, 5: -90.0}


def environment_turn(env: str) -> float:
    """The turn (deg) of a ``wall-K`` setting about the robot's base; 0 for ``wall`` and ``room``."""
    base, _, k = env.partition("-")
    if base not in ENVIRONMENTS or (k and (base != "wall" or not k.isdigit() or int(k) not in WALL_TURNS_DEG)):
        raise ValueError(f"unknown environment {env!r}; choose from wall, wall-2..wall-5, room")
    return WALL_TURNS_DEG[int(k)] if k else 0.0


def lighting(env: str) -> Lighting:
    light, turn = LIGHTING[env.partition("-")[0]], environment_turn(env)
    if not turn:
        return light
    direction = tuple(Rotation.from_euler("z", turn, degrees=True).apply(light.direction).tolist())
    return Lighting(direction, light.color, light.ambient, light.diffuse, light.shadow)


def build_environment(env: str, photos: list[Path], rng: np.random.Generator) -> None:
    """Build the static scene of an environment, textured with photos chosen by ``rng``."""
    order = rng.permutation(len(photos))
    textures = [p.loadTexture(str(photos[i % len(photos)])) for i in np.resize(order, 8)]
    grey = [1, 1, 1, 1]
    turn = environment_turn(env)
    spin = Rotation.from_euler("z", turn, degrees=True)

    def slab(half, pos, tex, euler=(0, 0, 0)):
        shape = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=grey)
        orientation = Rotation.from_euler("xyz", euler, degrees=True)
        body = p.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=shape,
            basePosition=spin.apply(pos).tolist() if turn else pos,
            baseOrientation=(spin * orientation if turn else orientation).as_quat().tolist(),
        )
        p.changeVisualShape(body, -1, textureUniqueId=tex)

    env = env.partition("-")[0]
    if env == "wall":
        slab([2.5, 2.5, 0.01], [0, 0, -0.01], textures[0])  # floor
        slab([0.02, 1.8, 1.2], [-0.55, 0, 1.0], textures[1])  # the wall close behind the robot
        slab([0.01, 0.25, 0.18], [-0.52, 0.55, 0.95], textures[2])  # posters
        slab([0.01, 0.2, 0.25], [-0.52, -0.6, 0.75], textures[3])
    elif env == "room":
        slab([4.0, 4.0, 0.01], [0, 0, -0.01], textures[0])
        slab([0.02, 3.5, 1.5], [-3.2, 0, 1.5], textures[1])  # far wall
        slab([3.5, 0.02, 1.5], [-0.5, 2.6, 1.5], textures[2])  # side walls
        slab([3.5, 0.02, 1.5], [-0.5, -2.6, 1.5], textures[3])
        slab([0.4, 0.7, 0.02], [-1.3, 0.9, 0.72], textures[4])  # a table and its legs
        for dx in (-0.35, 0.35):
            for dy in (-0.6, 0.6):
                slab([0.02, 0.02, 0.36], [-1.3 + dx, 0.9 + dy, 0.36], textures[4])
        slab([0.25, 0.45, 0.9], [-2.2, -1.2, 0.9], textures[5])  # a shelf
        slab([0.2, 0.2, 0.2], [-1.0, -0.7, 0.2], textures[6])  # boxes on the floor
        slab([0.15, 0.25, 0.12], [-1.6, 0.1, 0.12], textures[7], euler=(0, 0, 30))
    else:
        raise ValueError(f"unknown environment {env!r}; choose from {', '.join(ENVIRONMENTS)}")


# ----------------------------------------------------------------------------- the world


# The table of a multi-object collection (CollectConfig.extra_objects): in front of the robot, below the
# grid, its top in the lower part of the camera's view; the other objects stand on it at EXTRA_SLOTS_Y.
TABLE_CENTRE = (0.6, 0.0, 0.29)
TABLE_HALF = (0.16, 0.55, 0.01)
TABLE_RGBA = (0.62, 0.5, 0.38, 1.0)
REST_HEIGHT = {"mug": 0.05, "pitcher": 0.085, "remote": 0.012}  # upright, from the frame's origin to the base
EXTRA_X = (0.52, 0.68)  # the range of an extra object's x on the table
EXTRA_SLOTS_Y = {1: (0.28,), 2: (-0.28, 0.28)}  # more than two: spread evenly over +-0.38


def extra_placements(names: list[str], rng: np.random.Generator) -> list[tuple[str, float, float, float]]:
    """``(object, x, y, yaw_deg)`` of each extra object on the table: a slot each (a single one on
    either side), x and yaw drawn from ``rng``."""
    n = len(names)
    slots = list(EXTRA_SLOTS_Y.get(n) or np.linspace(-0.38, 0.38, n))
    if n == 1 and rng.random() < 0.5:
        slots = [-slots[0]]
    return [
        (name, float(rng.uniform(*EXTRA_X)), float(y), float(rng.uniform(-180, 180))) for name, y in zip(names, slots)
    ]


def hand_points(finger_opening: float = 0.04, n: int = 8000, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` points on the Panda's hand (:data:`HAND_LINKS`: the wrist's last link, the hand, the fingers
    ``finger_opening`` m apart each) in the grasp-target frame (E's), spread evenly by area: what the robot
    knows of the shape that hides part of the object it holds. A PyBullet client of its own."""
    import trimesh

    cid = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        robot = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True, physicsClientId=cid)
        for j, q in enumerate(REST_POSE):
            p.resetJointState(robot, j, q, physicsClientId=cid)
        for j in FINGER_JOINTS:
            p.resetJointState(robot, j, finger_opening, physicsClientId=cid)
        ee = p.getLinkState(robot, EE_LINK, computeForwardKinematics=True, physicsClientId=cid)
        to_ee = pose_inverse(np.array([*ee[4], *ee[5]]))
        meshes = []
        for shape in p.getVisualShapeData(robot, physicsClientId=cid):
            link = shape[1]
            if link not in HAND_LINKS:
                continue
            state = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=cid)
            # the visual origin is given in the URDF link frame (checked: the points' pixels cover 0.96 IoU
            # of PyBullet's own segmentation of these links)
            in_ee = pose_compose(
                to_ee, pose_compose(np.array([*state[4], *state[5]]), np.array([*shape[5], *shape[6]]))
            )
            mesh = trimesh.load(shape[4].decode(), force="mesh", process=False)
            mesh.apply_transform(pose_to_matrix(in_ee))
            meshes.append(mesh)
    finally:
        p.disconnect(physicsClientId=cid)
    points, _ = trimesh.sample.sample_surface(trimesh.util.concatenate(meshes), n, seed=seed)
    return np.asarray(points, np.float64)


class World:
    """One PyBullet connection holding the robot, one environment, (optionally) one held object and
    the extra objects standing on a table (``extras``: ``(object, x, y, yaw_deg)``)."""

    def __init__(
        self,
        camera: Camera,
        env: str,
        photos: list[Path],
        env_seed: int,
        obj: str | None,
        extras: list[tuple[str, float, float, float]] = (),
    ):
        self.client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.camera, self.env = camera, env
        build_environment(env, photos, np.random.default_rng(env_seed))
        self.robot = p.loadURDF("franka_panda/panda.urdf", useFixedBase=True)
        info = [p.getJointInfo(self.robot, j) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        # Null-space IK wants every movable joint: the 7 arm joints and the 2 fingers.
        self._ik_lower = [*self.lower.tolist(), 0.0, 0.0]
        self._ik_upper = [*self.upper.tolist(), 0.04, 0.04]
        self._ik_ranges = [u - lo for u, lo in zip(self._ik_upper, self._ik_lower)]
        self.object = build_object(obj) if obj is not None else None
        self.extras: dict[str, tuple[int, np.ndarray]] = {}  # object -> (body, pose in the robot frame)
        if extras:
            table = p.createVisualShape(p.GEOM_BOX, halfExtents=list(TABLE_HALF), rgbaColor=list(TABLE_RGBA))
            p.createMultiBody(baseMass=0, baseVisualShapeIndex=table, basePosition=list(TABLE_CENTRE))
        for name, x, y, yaw in extras:
            body = build_object(name)
            top = TABLE_CENTRE[2] + TABLE_HALF[2] + REST_HEIGHT[name]
            pose = np.array([x, y, top, *Rotation.from_euler("z", yaw, degrees=True).as_quat()])
            p.resetBasePositionAndOrientation(body, pose[:3].tolist(), pose[3:].tolist())
            self.extras[name] = (body, pose)
        self._view, self._proj = camera.view_matrix(), camera.projection_matrix()

    def close(self) -> None:
        p.disconnect(self.client)

    def set_joints(self, q: np.ndarray, finger_opening: float = 0.04) -> None:
        for j, v in zip(ARM_JOINTS, q):
            p.resetJointState(self.robot, j, float(v))
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, finger_opening)

    def ee_pose(self) -> np.ndarray:
        """The end-effector (grasp target) pose ``(7,)`` in the robot frame, from forward kinematics."""
        ls = p.getLinkState(self.robot, EE_LINK, computeForwardKinematics=True)
        return np.array([*ls[4], *ls[5]])

    def solve_ik(self, target: np.ndarray, pos_tol: float = 0.002, rot_tol_deg: float = 1.0) -> np.ndarray | None:
        """Joint angles reaching ``target`` ``(7,)`` within tolerance and joint limits, else ``None``.

        Tries each of :data:`IK_STARTS`, plain and with null-space limits, always in the same order, so
        the answer does not depend on the order of targets. ``None`` is a real kinematic failure.
        """
        for start in IK_STARTS:
            for null_space in (False, True):
                q = self._ik_from(target, np.array(start), null_space)
                if q is None:
                    continue
                reached = self.ee_pose()
                if (
                    np.linalg.norm(reached[:3] - target[:3]) <= pos_tol
                    and rotation_error_deg(reached[3:], target[3:]) <= rot_tol_deg
                ):
                    return q
        return None

    def _ik_from(self, target: np.ndarray, start: np.ndarray, null_space: bool) -> np.ndarray | None:
        self.set_joints(start)
        limits = {}
        if null_space:
            limits = dict(
                lowerLimits=self._ik_lower,
                upperLimits=self._ik_upper,
                jointRanges=self._ik_ranges,
                restPoses=[*start.tolist(), 0.04, 0.04],
            )
        for _ in range(6):  # PyBullet's damped least squares converges over repeated calls
            sol = p.calculateInverseKinematics(
                self.robot,
                EE_LINK,
                target[:3].tolist(),
                target[3:].tolist(),
                maxNumIterations=100,
                residualThreshold=1e-7,
                **limits,
            )
            q = np.array(sol[:7])
            self.set_joints(q)
        if np.any(q < self.lower - 1e-4) or np.any(q > self.upper + 1e-4):
            return None
        return q

    def place_object(self, pose: np.ndarray | None) -> None:
        if self.object is not None:
            pos, q = ([0, 0, -5], [0, 0, 0, 1]) if pose is None else (pose[:3].tolist(), pose[3:].tolist())
            p.resetBasePositionAndOrientation(self.object, pos, q)

    def object_pose(self) -> np.ndarray:
        pos, q = p.getBasePositionAndOrientation(self.object)
        return np.array([*pos, *q])

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB ``(H, W, 3)`` uint8 and the object's visible mask ``(H, W)`` bool; the extra objects'
        visible masks are left in ``extra_masks``, the robot's (gripper and arm links) in ``robot_mask``."""
        light = lighting(self.env)
        cam = self.camera
        _, _, rgba, _, seg = p.getCameraImage(
            cam.width,
            cam.height,
            self._view,
            self._proj,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=light.direction,
            lightColor=light.color,
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=0.1,
            shadow=light.shadow,
        )
        rgb = np.reshape(np.asarray(rgba, dtype=np.uint8), (cam.height, cam.width, 4))[..., :3]
        seg = np.reshape(np.asarray(seg), (cam.height, cam.width))
        mask = (seg == self.object) if self.object is not None else np.zeros(seg.shape, bool)
        self.extra_masks = {name: seg == body for name, (body, _) in self.extras.items()}
        self.robot_mask = seg == self.robot
        return np.ascontiguousarray(rgb), mask
