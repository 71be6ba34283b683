"""A mid-wheel-drive powered wheelchair in PyBullet, driven only through its wheel joints.

The chair is generated as URDF text from :class:`ChairParams`: a chassis that carries the
seat and the occupant's mass, two driven wheels on one axle, and four passive ball casters
(front and rear), as on mid-wheel-drive indoor chairs. The base link's frame is the axle
midpoint on the ground; its centre of mass lies above and ahead of it, so the pose PyBullet
reports for the base (the centre of mass) is converted back to the axle midpoint here.

Commands ``(v, omega)`` are rate-limited to the acceleration limits and clipped to the speed
limits, then turned into wheel-joint ``VELOCITY_CONTROL`` targets with a torque limit. Nothing
here ever resets the chair's pose after spawning it.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Chair", "ChairParams", "ChairState", "chair_urdf"]

# Collision groups: rays test only SCENE_GROUP, so neither the chair nor the floor shows in the grid.
SCENE_GROUP = 1
CHAIR_GROUP = 2
FLOOR_GROUP = 4
# What the scene collides with: the chair, and rays (whose own group is 1); never the floor
# or itself, so that static pieces resting on the floor cost nothing per step.
SCENE_MASK = CHAIR_GROUP | SCENE_GROUP


@dataclass(frozen=True)
class ChairParams:
    """Physical parameters and limits (SI units).

    Indoor limits follow the project's contract: at most 1.2 m/s, 1.0 m/s^2 and 1.5 rad/s.
    """

    wheel_radius_m: float = 0.17
    track_m: float = 0.56
    length_m: float = 0.90
    width_m: float = 0.64
    chassis_mass_kg: float = 50.0
    wheel_mass_kg: float = 5.0
    occupant_mass_kg: float = 75.0
    com_height_m: float = 0.45
    com_ahead_m: float = 0.03
    caster_radius_m: float = 0.04
    max_speed_mps: float = 1.0
    max_reverse_mps: float = 0.4
    max_accel_mps2: float = 0.8
    max_yaw_rate_radps: float = 1.2
    max_yaw_accel_radps2: float = 2.0
    wheel_torque_limit_nm: float = 60.0
    wheel_friction: float = 1.0
    inflation_margin_m: float = 0.06

    def __post_init__(self) -> None:
        positive = [
            "wheel_radius_m", "track_m", "length_m", "width_m", "chassis_mass_kg", "wheel_mass_kg",
            "com_height_m", "caster_radius_m", "max_speed_mps", "max_accel_mps2",
            "max_yaw_rate_radps", "max_yaw_accel_radps2", "wheel_torque_limit_nm", "wheel_friction",
        ]  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.occupant_mass_kg < 0 or self.max_reverse_mps < 0 or self.inflation_margin_m < 0:
            raise ValueError("occupant_mass_kg, max_reverse_mps and inflation_margin_m must be >= 0")
        if self.max_speed_mps > 1.2 or self.max_accel_mps2 > 1.0 or self.max_yaw_rate_radps > 1.5:
            raise ValueError("indoor limits: max_speed_mps <= 1.2, max_accel_mps2 <= 1.0, max_yaw_rate_radps <= 1.5")
        if self.track_m >= self.width_m + 0.1:
            raise ValueError(f"track_m ({self.track_m}) must fit the chair's width_m ({self.width_m})")

    @property
    def total_mass_kg(self) -> float:
        return self.chassis_mass_kg + 2 * self.wheel_mass_kg + self.occupant_mass_kg

    @property
    def inflation_radius_m(self) -> float:
        """C-space inflation: half the width plus a margin (mid-wheel drive turns about its centre)."""
        return 0.5 * self.width_m + self.inflation_margin_m


def _box_inertia(m, sx, sy, sz):
    return m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12


def chair_urdf(p: ChairParams) -> str:
    """URDF text of the chair. The base frame is the axle midpoint on the ground."""
    r = p.wheel_radius_m
    body_mass = p.chassis_mass_kg + p.occupant_mass_kg
    chassis_z = r + 0.05
    chassis_h = 0.12
    ixx, iyy, izz = _box_inertia(body_mass, p.length_m, p.width_m, 2 * p.com_height_m)
    wheel_ixx = p.wheel_mass_kg * (3 * r**2 + 0.06**2) / 12
    wheel_iyy = p.wheel_mass_kg * r**2 / 2
    caster_x = 0.5 * p.length_m - p.caster_radius_m - 0.04
    caster_y = 0.5 * p.width_m - p.caster_radius_m - 0.04
    seat_z = chassis_z + 0.25
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="wheelchair">',
        '  <link name="base">',
        "    <inertial>",
        f'      <origin xyz="{p.com_ahead_m} 0 {p.com_height_m}"/>',
        f'      <mass value="{body_mass}"/>',
        f'      <inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/>',
        "    </inertial>",
        "    <visual>",
        f'      <origin xyz="0 0 {chassis_z}"/>',
        f'      <geometry><box size="{p.length_m} {p.width_m - 0.14} {chassis_h}"/></geometry>',
        '      <material name="frame"><color rgba="0.2 0.2 0.25 1"/></material>',
        "    </visual>",
        "    <visual>",
        f'      <origin xyz="0 0 {seat_z}"/>',
        f'      <geometry><box size="0.5 {p.width_m - 0.1} 0.1"/></geometry>',
        '      <material name="seat"><color rgba="0.1 0.3 0.7 1"/></material>',
        "    </visual>",
        "    <visual>",
        f'      <origin xyz="-0.22 0 {seat_z + 0.3}"/>',
        f'      <geometry><box size="0.08 {p.width_m - 0.1} 0.55"/></geometry>',
        '      <material name="seat"/>',
        "    </visual>",
        "    <collision>",
        f'      <origin xyz="0 0 {chassis_z + 0.15}"/>',
        f'      <geometry><box size="{p.length_m} {p.width_m} {chassis_h + 0.3}"/></geometry>',
        "    </collision>",
        "  </link>",
    ]
    for side, y in (("left", 0.5 * p.track_m), ("right", -0.5 * p.track_m)):
        parts += [
            f'  <link name="{side}_wheel">',
            "    <inertial>",
            f'      <mass value="{p.wheel_mass_kg}"/>',
            f'      <inertia ixx="{wheel_ixx}" iyy="{wheel_iyy}" izz="{wheel_ixx}" ixy="0" ixz="0" iyz="0"/>',
            "    </inertial>",
            '    <visual><origin rpy="1.5707963 0 0"/>',
            f'      <geometry><cylinder radius="{r}" length="0.06"/></geometry>',
            '      <material name="tyre"><color rgba="0.05 0.05 0.05 1"/></material>',
            "    </visual>",
            # A sphere rolls on the floor with one stable contact, where Bullet's cylinder
            # contact wanders and lets the chair yaw with the wheels turning equally. The wheels
            # touch only the floor; the chassis box (full width) carries contact with the scene.
            f'    <collision><geometry><sphere radius="{r}"/></geometry></collision>',
            "  </link>",
            f'  <joint name="{side}_wheel_joint" type="continuous">',
            '    <parent link="base"/>',
            f'    <child link="{side}_wheel"/>',
            f'    <origin xyz="0 {y} {r}"/>',
            '    <axis xyz="0 1 0"/>',
            "  </joint>",
        ]
    for name, x, y in (
        ("front_left", caster_x, caster_y),
        ("front_right", caster_x, -caster_y),
        ("rear_left", -caster_x, caster_y),
        ("rear_right", -caster_x, -caster_y),
    ):
        parts += [
            f'  <link name="{name}_caster">',
            '    <inertial><mass value="0.5"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>',
            f'    <visual><geometry><sphere radius="{p.caster_radius_m}"/></geometry><material name="tyre"/></visual>',
            f'    <collision><geometry><sphere radius="{p.caster_radius_m}"/></geometry></collision>',
            "  </link>",
            f'  <joint name="{name}_caster_joint" type="fixed">',
            '    <parent link="base"/>',
            f'    <child link="{name}_caster"/>',
            # 4 mm clear of the floor, so the driven wheels always carry the load.
            f'    <origin xyz="{x} {y} {p.caster_radius_m + 0.004}"/>',
            "  </joint>",
        ]
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


@dataclass(frozen=True)
class ChairState:
    """The chair's state at one instant.

    Attributes
    ----------
    xy_m : ndarray (2,)
        Axle midpoint, ground truth, world metres.
    yaw_rad : float
        Heading, ground truth.
    odom_xy_m, odom_yaw_rad
        The same from wheel odometry.
    v_mps, omega_radps : float
        Measured forward speed and yaw rate (from the wheels).
    wheel_radps : ndarray (2,)
        Measured left and right wheel speeds.
    tilt_rad : float
        Angle between the chair's up axis and the world's.
    """

    xy_m: np.ndarray
    yaw_rad: float
    odom_xy_m: np.ndarray
    odom_yaw_rad: float
    v_mps: float
    omega_radps: float
    wheel_radps: np.ndarray
    tilt_rad: float


class Chair:
    """A spawned chair in one PyBullet client.

    Parameters
    ----------
    client : int
        The physics client id (passed explicitly, never global).
    params : ChairParams
    start_xy_m : (2,)
    start_yaw_rad : float
    """

    def __init__(self, client: int, params: ChairParams, start_xy_m, start_yaw_rad: float):
        from hfnav.sim import import_pybullet

        pb = import_pybullet()

        self.pb, self.client, self.params = pb, client, params
        with tempfile.TemporaryDirectory() as tmp:
            urdf = Path(tmp) / "wheelchair.urdf"
            urdf.write_text(chair_urdf(params))
            self.body = pb.loadURDF(
                str(urdf),
                [float(start_xy_m[0]), float(start_xy_m[1]), 0.002],
                pb.getQuaternionFromEuler([0, 0, float(start_yaw_rad)]),
                physicsClientId=client,
            )
        self.joint = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=client)):
            name = pb.getJointInfo(self.body, j, physicsClientId=client)[1].decode()
            self.joint[name] = j
        self.wheels = (self.joint["left_wheel_joint"], self.joint["right_wheel_joint"])
        for link in range(-1, pb.getNumJoints(self.body, physicsClientId=client)):
            mask = FLOOR_GROUP if link in self.wheels else SCENE_GROUP | FLOOR_GROUP
            pb.setCollisionFilterGroupMask(self.body, link, CHAIR_GROUP, mask, physicsClientId=client)
        for name, j in self.joint.items():
            if name.endswith("_caster_joint"):
                pb.changeDynamics(
                    self.body, j, lateralFriction=0.0, rollingFriction=0.0, spinningFriction=0.0,
                    physicsClientId=client,
                )  # fmt: skip
        for j in self.wheels:
            pb.changeDynamics(self.body, j, lateralFriction=params.wheel_friction, physicsClientId=client)
            pb.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0,
                                     physicsClientId=client)  # fmt: skip
        inertial = pb.getDynamicsInfo(self.body, -1, physicsClientId=client)
        self._com_from_base = pb.invertTransform(inertial[3], inertial[4])
        self.command = np.zeros(2)  # the rate-limited (v, omega) being applied
        self.odom_xy_m = np.array(start_xy_m, dtype=float)
        self.odom_yaw_rad = float(start_yaw_rad)
        self.wheel_command_radps = np.zeros(2)

    # -- pose ---------------------------------------------------------------------------------
    def world_from_base(self):
        """Position (3,) and quaternion (4,) of the axle midpoint frame."""
        pb = self.pb
        com_pos, com_orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        return pb.multiplyTransforms(com_pos, com_orn, *self._com_from_base)

    def state(self) -> ChairState:
        pb = self.pb
        pos, orn = self.world_from_base()
        yaw = pb.getEulerFromQuaternion(orn)[2]
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        tilt = math.acos(max(-1.0, min(1.0, rot[2, 2])))
        wl, wr = (pb.getJointState(self.body, j, physicsClientId=self.client)[1] for j in self.wheels)
        r, track = self.params.wheel_radius_m, self.params.track_m
        v = r * (wl + wr) / 2
        omega = r * (wr - wl) / track
        return ChairState(
            np.array(pos[:2]), yaw, self.odom_xy_m.copy(), self.odom_yaw_rad, v, omega, np.array([wl, wr]), tilt
        )

    def update_odometry(self, dt_s: float) -> None:
        """Integrate the wheel speeds over ``dt_s`` (midpoint rule); call after every physics step."""
        pb = self.pb
        (_, wl, _, _), (_, wr, _, _) = pb.getJointStates(self.body, self.wheels, physicsClientId=self.client)
        r, track = self.params.wheel_radius_m, self.params.track_m
        v, omega = r * (wl + wr) / 2, r * (wr - wl) / track
        yaw_mid = self.odom_yaw_rad + 0.5 * omega * dt_s
        self.odom_xy_m += v * dt_s * np.array([math.cos(yaw_mid), math.sin(yaw_mid)])
        yaw = self.odom_yaw_rad + omega * dt_s
        self.odom_yaw_rad = math.atan2(math.sin(yaw), math.cos(yaw))

    # -- actuation ----------------------------------------------------------------------------
    def limit(self, v_mps: float, omega_radps: float, dt_s: float) -> np.ndarray:
        """Clip a request to the speed limits and rate-limit it to the acceleration limits."""
        p = self.params
        # Scalar arithmetic: this runs before every physics step.
        v = min(max(float(v_mps), -p.max_reverse_mps), p.max_speed_mps)
        w = min(max(float(omega_radps), -p.max_yaw_rate_radps), p.max_yaw_rate_radps)
        dv, dw = p.max_accel_mps2 * dt_s, p.max_yaw_accel_radps2 * dt_s
        v0, w0 = float(self.command[0]), float(self.command[1])
        self.command = np.array([v0 + min(max(v - v0, -dv), dv), w0 + min(max(w - w0, -dw), dw)])
        return self.command

    def apply(self, physics_dt_s: float) -> None:
        """Send the current command to the wheel joints; called before every physics step."""
        pb = self.pb
        v, omega = self.command
        r, half = self.params.wheel_radius_m, 0.5 * self.params.track_m
        wl, wr = (v - omega * half) / r, (v + omega * half) / r
        self.wheel_command_radps = np.array([wl, wr])
        for j, target in zip(self.wheels, (wl, wr), strict=True):
            pb.setJointMotorControl2(
                self.body, j, pb.VELOCITY_CONTROL, targetVelocity=target,
                force=self.params.wheel_torque_limit_nm, physicsClientId=self.client,
            )  # fmt: skip
