"""A 7-DOF arm with a parallel gripper, written from published kinematic parameters, as URDF and MJCF.

The arm is the Barrett WAM (the arm of the drink-making robot of the thesis, chapter 5), from the
standard Denavit-Hartenberg table of its published kinematics (Barrett WAM manual; link lengths rounded
to the millimetre)::

    joint   a_i [m]   alpha_i   d_i [m]   range [rad]
    1        0        -pi/2      0        [-2.6, 2.6]
    2        0         pi/2      0        [-2.0, 2.0]
    3        0.045    -pi/2      0.55     [-2.8, 2.8]
    4       -0.045     pi/2      0        [-0.9, 3.1]
    5        0        -pi/2      0.3      [-4.76, 1.24]
    6        0         pi/2      0        [-1.6, 1.6]
    7        0         0         0.06     [-3.0, 3.0]

with frame i = frame (i-1) * Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i). The base stands on a pedestal of
height ``base_height``; a gripper of two sliding fingers sits on the last frame, and its tool point (the
"end effector" whose position the reward features read) lies ``tool_length`` along the last frame's z axis.

Both descriptions are generated here from that one table, independently: :func:`urdf` (each joint's origin
the previous row's fixed transform, ``xyz = (a, 0, d)``, ``rpy = (alpha, 0, 0)``), which Pinocchio loads for
forward kinematics, and :func:`mjcf` (nested bodies with positions and quaternions, capsule geometry, masses
position actuators and gravity compensation), which MuJoCo loads to simulate and render, with an optional
scene of objects around the arm. Nothing is downloaded: the arm exists only as these generated strings. The tests check that the
two agree on the tool point and every link frame to 1e-9 over random configurations.
:class:`KinematicsCache` runs Pinocchio's forward kinematics once per distinct configuration of an arm on a
lattice of joint angles.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from npbrs.errors import ConfigError

__all__ = [
    "ArmKinematics",
    "KinematicsCache",
    "NUM_JOINTS",
    "SceneObject",
    "WAM",
    "dh_forward",
    "mjcf",
    "mujoco_model",
    "pinocchio_model",
    "urdf",
]


@dataclasses.dataclass(frozen=True)
class ArmKinematics:
    """The arm's kinematic parameters (module docstring): DH rows, joint ranges, base and tool.

    Attributes
    ----------
    a, alpha, d : tuple of 7 float
        Standard DH parameters of each joint (metres, radians).
    lower, upper : tuple of 7 float
        Joint ranges (radians).
    base_height : float
        Height of joint 1's axis above the floor (metres).
    tool_length : float
        Distance of the tool point from the last frame's origin along its z axis (metres).
    finger_travel : float
        How far each finger slides from closed (0) to open (metres).
    link_mass : tuple of 7 float
        Masses of the links (kg), for simulation only.
    """

    a: tuple[float, ...] = (0.0, 0.0, 0.045, -0.045, 0.0, 0.0, 0.0)
    alpha: tuple[float, ...] = (-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2,
                                math.pi / 2, 0.0)
    d: tuple[float, ...] = (0.0, 0.0, 0.55, 0.0, 0.3, 0.0, 0.06)
    lower: tuple[float, ...] = (-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0)
    upper: tuple[float, ...] = (2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0)
    base_height: float = 0.6
    tool_length: float = 0.12
    finger_travel: float = 0.04
    link_mass: tuple[float, ...] = (10.8, 3.9, 1.8, 2.4, 0.4, 0.4, 0.1)

    def __post_init__(self):
        for name in ("a", "alpha", "d", "lower", "upper", "link_mass"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 7 or not all(math.isfinite(v) for v in values):
                raise ConfigError(f"arm kinematics {name} must hold 7 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, values)
        if not all(lo < hi for lo, hi in zip(self.lower, self.upper)):
            raise ConfigError("arm joint ranges must have lower < upper for every joint")
        for name in ("base_height", "tool_length", "finger_travel"):
            if not float(getattr(self, name)) >= 0:
                raise ConfigError(f"arm kinematics {name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def num_joints(self) -> int:
        return 7


#: the Barrett WAM's published kinematics
WAM = ArmKinematics()

#: the arm's joints (the gripper aside)
NUM_JOINTS = 7
JOINT_NAMES = tuple(f"joint{i}" for i in range(1, NUM_JOINTS + 1))
FINGER_NAMES = ("finger_left", "finger_right")
TOOL_FRAME = "tool"


@dataclasses.dataclass(frozen=True)
class SceneObject:
    """Something in the scene around the arm, for rendering (it plays no part in the kinematics).

    Attributes
    ----------
    name : str
    position : 3 floats
        Centre of the object's base on the table (metres, world frame).
    shape : "cylinder", "box" or "marker" (a flat disc on the table)
    size : tuple of float
        MuJoCo geom size: (radius, half height) for a cylinder, half extents for a box, (radius,) for a marker.
    rgba : 4 floats
    movable : bool
        A mocap body that a renderer may move (an object the gripper carries); fixed otherwise.
    """

    name: str
    position: tuple[float, float, float]
    shape: str = "cylinder"
    size: tuple[float, ...] = (0.035, 0.06)
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)
    movable: bool = True


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def urdf(kin: ArmKinematics = WAM, name: str = "arm") -> str:
    """The arm as URDF: links ``base``, ``link1``..``link7``, ``hand``, two prismatic fingers and the
    ``tool`` frame (a fixed joint), with joint i's origin the fixed part of DH row i-1."""
    links = ["base", *(f"link{i}" for i in range(1, 8))]
    parts = [f'<robot name="{name}">', '  <link name="world"/>']
    for link in [*links, "hand", *FINGER_NAMES, TOOL_FRAME]:
        parts.append(f'  <link name="{link}"><inertial><origin xyz="0 0 0"/><mass value="0.1"/>'
                     '<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>')
    parts.append(f'  <joint name="base_mount" type="fixed"><parent link="world"/><child link="base"/>'
                 f'<origin xyz="0 0 {kin.base_height!r}" rpy="0 0 0"/></joint>')
    for i in range(7):
        if i == 0:
            xyz, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:
            xyz, rpy = (kin.a[i - 1], 0.0, kin.d[i - 1]), (kin.alpha[i - 1], 0.0, 0.0)
        parts.append(
            f'  <joint name="{JOINT_NAMES[i]}" type="revolute"><parent link="{links[i]}"/>'
            f'<child link="{links[i + 1]}"/><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{kin.lower[i]!r}" upper="{kin.upper[i]!r}" effort="1000" velocity="10"/></joint>')
    parts.append(f'  <joint name="hand_mount" type="fixed"><parent link="link7"/><child link="hand"/>'
                 f'<origin xyz="{_fmt((kin.a[6], 0.0, kin.d[6]))}" rpy="{_fmt((kin.alpha[6], 0.0, 0.0))}"/></joint>')
    for sign, finger in zip((1.0, -1.0), FINGER_NAMES):
        parts.append(
            f'  <joint name="{finger}" type="prismatic"><parent link="hand"/><child link="{finger}"/>'
            f'<origin xyz="0 {sign * 0.01!r} 0.06" rpy="0 0 0"/><axis xyz="0 {sign!r} 0"/>'
            f'<limit lower="0" upper="{kin.finger_travel!r}" effort="100" velocity="1"/></joint>')
    parts.append(f'  <joint name="tool_mount" type="fixed"><parent link="hand"/><child link="{TOOL_FRAME}"/>'
                 f'<origin xyz="0 0 {kin.tool_length!r}" rpy="0 0 0"/></joint>')
    parts.append("</robot>")
    return "\n".join(parts)


def _quat_x(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0)


def _look_at(eye, target) -> np.ndarray:
    """MuJoCo camera ``xyaxes`` for a camera at ``eye`` looking at ``target`` with the world z up."""
    forward = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    return np.concatenate([right, np.cross(right, forward)])


def mjcf(kin: ArmKinematics = WAM, objects: tuple[SceneObject, ...] = (), *, name: str = "arm",
         floor: bool = True, table: tuple[float, ...] | None = None,
         camera: tuple = ((1.75, -1.05, 1.3), (0.6, 0.0, 0.55))) -> str:
    """The arm as MJCF, optionally in a scene.

    Bodies ``link1``..``link7`` nest with ``pos = (a, 0, d)`` and ``quat = Rx(alpha)`` of the previous DH
    row; hinge joints about z carry the ranges; capsules between successive origins give the links a shape;
    position actuators ``act1``..``act7`` and ``act_fingers`` (one actuator drives both fingers through an
    equality constraint) let :func:`mujoco.mj_step` track commanded angles. The tool point is the site
    ``tool``. ``objects`` become bodies (mocap bodies when movable), ``table`` = (x, y, half x, half y, top z)
    a box under them; the camera ``front`` sits at ``camera[0]`` looking at ``camera[1]``.
    """
    parts = [f'<mujoco model="{name}">', '  <compiler angle="radian" autolimits="true"/>',
             '  <option timestep="0.002" gravity="0 0 -9.81"/>',
             '  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="2048"/></visual>',
             '  <default><joint damping="2" armature="0.05"/><geom contype="0" conaffinity="0"/>'
             '<position kp="300" forcelimited="false"/></default>',
             '  <asset><texture name="grid" type="2d" builtin="checker" rgb1=".85 .85 .85" rgb2=".7 .7 .7" '
             'width="256" height="256"/><material name="grid" texture="grid" texrepeat="8 8"/>'
             '<texture name="sky" type="skybox" builtin="gradient" rgb1=".6 .75 .9" rgb2=".95 .95 1" '
             'width="64" height="64"/></asset>',
             "  <worldbody>",
             '    <light name="key" pos="0.5 -1.5 3" dir="-0.2 0.5 -1" directional="true" diffuse=".7 .7 .7"/>',
             '    <light name="fill" pos="-1 1 2.5" dir="0.3 -0.3 -1" directional="true" diffuse=".3 .3 .3"/>',
             f'    <camera name="front" pos="{_fmt(camera[0])}" xyaxes="{_fmt(_look_at(*camera))}"/>']
    if floor:
        parts.append('    <geom name="floor" type="plane" size="3 3 0.1" material="grid"/>')
    parts.append(f'    <geom name="pedestal" type="cylinder" pos="0 0 {kin.base_height / 2!r}" '
                 f'size="0.12 {kin.base_height / 2!r}" rgba=".3 .3 .35 1"/>')
    if table is not None:
        x, y, hx, hy, top = (float(v) for v in table)
        parts.append(f'    <geom name="table" type="box" pos="{x!r} {y!r} {top / 2!r}" '
                     f'size="{hx!r} {hy!r} {top / 2!r}" rgba=".55 .4 .25 1"/>')
    for obj in objects:
        pos = _fmt(obj.position)
        if obj.shape == "marker":
            geom = (f'<geom type="cylinder" pos="0 0 0.001" size="{obj.size[0]!r} 0.001" '
                    f'rgba="{_fmt(obj.rgba)}"/>')
        elif obj.shape == "box":
            geom = f'<geom type="box" pos="0 0 {obj.size[2]!r}" size="{_fmt(obj.size)}" rgba="{_fmt(obj.rgba)}"/>'
        elif obj.shape == "cylinder":
            geom = (f'<geom type="cylinder" pos="0 0 {obj.size[1]!r}" size="{_fmt(obj.size)}" '
                    f'rgba="{_fmt(obj.rgba)}"/>')
        else:
            raise ConfigError(f"scene object {obj.name!r}: unknown shape {obj.shape!r} (cylinder, box or marker)")
        mocap = ' mocap="true"' if obj.movable else ""
        parts.append(f'    <body name="{obj.name}" pos="{pos}"{mocap}>{geom}</body>')

    indent = "    "
    parts.append(f'{indent}<body name="base" pos="0 0 {kin.base_height!r}">')
    depth = 1
    for i in range(7):
        if i == 0:
            pos, quat = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
        else:
            pos, quat = (kin.a[i - 1], 0.0, kin.d[i - 1]), _quat_x(kin.alpha[i - 1])
        pad = indent + "  " * depth
        parts.append(f'{pad}<body name="link{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" gravcomp="1">')
        parts.append(f'{pad}  <joint name="{JOINT_NAMES[i]}" type="hinge" axis="0 0 1" '
                     f'range="{kin.lower[i]!r} {kin.upper[i]!r}"/>')
        parts.append(f'{pad}  <inertial pos="0 0 0" mass="{kin.link_mass[i]!r}" diaginertia="0.02 0.02 0.02"/>')
        # a capsule from this frame's origin to the next one: Tz(d_i) then Tx(a_i), in this frame
        end = (kin.a[i], 0.0, kin.d[i])
        radius = 0.06 if i < 2 else (0.045 if i < 4 else 0.035)
        if math.hypot(*end) > 1e-9:
            parts.append(f'{pad}  <geom type="capsule" fromto="0 0 0 {kin.a[i]!r} 0 {kin.d[i]!r}" '
                         f'size="{radius!r}" rgba=".82 .82 .86 1"/>')
        else:
            parts.append(f'{pad}  <geom type="sphere" size="{radius!r}" rgba=".82 .82 .86 1"/>')
        depth += 1
    pad = indent + "  " * depth
    parts.append(f'{pad}<body name="hand" pos="{_fmt((kin.a[6], 0.0, kin.d[6]))}" '
                 f'quat="{_fmt(_quat_x(kin.alpha[6]))}" gravcomp="1">')
    parts.append(f'{pad}  <inertial pos="0 0 0.03" mass="0.5" diaginertia="0.002 0.002 0.002"/>')
    parts.append(f'{pad}  <geom type="box" pos="0 0 0.03" size="0.03 0.06 0.03" rgba=".25 .25 .3 1"/>')
    for sign, finger in zip((1.0, -1.0), FINGER_NAMES):
        parts.append(f'{pad}  <body name="{finger}" pos="0 {sign * 0.01!r} 0.06" gravcomp="1">')
        parts.append(f'{pad}    <joint name="{finger}" type="slide" axis="0 {sign!r} 0" range="0 {kin.finger_travel!r}"/>')
        parts.append(f'{pad}    <inertial pos="0 0 0.03" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>')
        parts.append(f'{pad}    <geom type="box" pos="0 0 0.035" size="0.008 0.008 0.035" rgba=".2 .2 .2 1"/>')
        parts.append(f"{pad}  </body>")
    parts.append(f'{pad}  <site name="{TOOL_FRAME}" pos="0 0 {kin.tool_length!r}" size="0.01" rgba="1 0 0 1"/>')
    parts.append(f"{pad}</body>")
    for level in range(depth, 0, -1):
        parts.append(indent + "  " * (level - 1) + "</body>")
    parts.append("  </worldbody>")
    parts.append('  <equality><joint joint1="finger_left" joint2="finger_right" polycoef="0 1 0 0 0"/></equality>')
    parts.append("  <actuator>")
    for i, joint in enumerate(JOINT_NAMES):
        parts.append(f'    <position name="act{i + 1}" joint="{joint}" ctrlrange="{kin.lower[i]!r} {kin.upper[i]!r}"/>')
    parts.append(f'    <position name="act_fingers" joint="finger_left" kp="50" ctrlrange="0 {kin.finger_travel!r}"/>')
    parts.append("  </actuator>")
    parts.append("</mujoco>")
    return "\n".join(parts)


def pinocchio_model(kin: ArmKinematics = WAM):
    """``(model, data, tool_frame_id)`` of the URDF in Pinocchio (configuration: 7 joints, 2 fingers)."""
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf(kin))
    return model, model.createData(), model.getFrameId(TOOL_FRAME)


def mujoco_model(kin: ArmKinematics = WAM, objects: tuple[SceneObject, ...] = (), **kwargs):
    """The MJCF compiled by MuJoCo: ``(model, data)``."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(mjcf(kin, objects, **kwargs))
    return model, mujoco.MjData(model)


def dh_forward(q, kin: ArmKinematics = WAM) -> np.ndarray:
    """The tool point straight from the DH table, for joint angles ``q`` (..., 7): positions (..., 3).

    T = Tz(base_height) prod_i [Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)] Tz(tool_length), vectorised in numpy
    (a third, independent computation that the tests compare with Pinocchio and MuJoCo)."""
    q = np.asarray(q, dtype=np.float64)
    shape = q.shape[:-1]
    transform = np.broadcast_to(np.eye(4), (*shape, 4, 4)).copy()
    transform[..., 2, 3] = kin.base_height
    for i in range(7):
        c, s = np.cos(q[..., i]), np.sin(q[..., i])
        ca, sa = math.cos(kin.alpha[i]), math.sin(kin.alpha[i])
        row = np.zeros((*shape, 4, 4))
        row[..., 0, 0], row[..., 0, 1], row[..., 0, 2], row[..., 0, 3] = c, -s * ca, s * sa, kin.a[i] * c
        row[..., 1, 0], row[..., 1, 1], row[..., 1, 2], row[..., 1, 3] = s, c * ca, -c * sa, kin.a[i] * s
        row[..., 2, 1], row[..., 2, 2], row[..., 2, 3] = sa, ca, kin.d[i]
        row[..., 3, 3] = 1.0
        transform = transform @ row
    return transform[..., :3, 3] + kin.tool_length * transform[..., :3, 2]


class KinematicsCache:
    """Forward kinematics of arm configurations, computed by Pinocchio once per distinct configuration.

    Configurations are lattice points k (7 integers) packed into one int64 key; the cache holds sorted keys
    and, per key, the tool point (3) and the tool's approach axis (3). :meth:`lookup` computes the missing
    keys of a batch in one pass and gathers the rest (``np.searchsorted``).
    """

    def __init__(self, kin: ArmKinematics, home: np.ndarray, step: float, k_low: np.ndarray, k_high: np.ndarray):
        import pinocchio as pin

        self._pin = pin
        self._model, self._data, self._frame = pinocchio_model(kin)
        self._nq = self._model.nq
        self.home, self.step = home, step
        self.k_low = k_low
        self.radix = (k_high - k_low + 1).astype(np.int64)
        self._keys = np.zeros(0, dtype=np.int64)
        self._values = np.zeros((0, 6))
        #: number of Pinocchio forward-kinematics calls made so far
        self.fk_calls = 0

    def keys(self, k: np.ndarray) -> np.ndarray:
        """Pack lattice points (..., 7) into int64 keys (...)."""
        shifted = (np.asarray(k, dtype=np.int64) - self.k_low)
        key = np.zeros(shifted.shape[:-1], dtype=np.int64)
        for j in range(NUM_JOINTS):
            key = key * self.radix[j] + shifted[..., j]
        return key

    def _unpack(self, key: np.ndarray) -> np.ndarray:
        k = np.empty((*key.shape, NUM_JOINTS), dtype=np.int64)
        rest = key.copy()
        for j in range(NUM_JOINTS - 1, -1, -1):
            k[..., j] = rest % self.radix[j]
            rest //= self.radix[j]
        return k + self.k_low

    def _compute(self, keys: np.ndarray) -> np.ndarray:
        pin = self._pin
        q_all = self.home + self.step * self._unpack(keys)
        out = np.empty((len(keys), 6))
        q = np.zeros(self._nq)
        for n in range(len(keys)):
            q[:NUM_JOINTS] = q_all[n]
            pin.forwardKinematics(self._model, self._data, q)
            placement = pin.updateFramePlacement(self._model, self._data, self._frame)
            out[n, :3] = placement.translation
            out[n, 3:] = placement.rotation[:, 2]
        self.fk_calls += len(keys)
        return out

    def lookup(self, k: np.ndarray) -> np.ndarray:
        """Tool point and approach axis (..., 6) of lattice points k (..., 7)."""
        key = self.keys(k)
        flat = key.ravel()
        unique = np.unique(flat)
        pos = np.searchsorted(self._keys, unique)
        known = (pos < len(self._keys)) & (self._keys[np.minimum(pos, len(self._keys) - 1)] == unique) \
            if len(self._keys) else np.zeros(len(unique), dtype=bool)
        missing = unique[~known]
        if len(missing):
            keys = np.concatenate([self._keys, missing])
            values = np.concatenate([self._values, self._compute(missing)])
            order = np.argsort(keys, kind="stable")
            self._keys, self._values = keys[order], values[order]
        return self._values[np.searchsorted(self._keys, flat)].reshape(*key.shape, 6)

    def __len__(self) -> int:
        return len(self._keys)
