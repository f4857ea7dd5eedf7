"""arm3d: a spatial arm with a base yaw joint and two pitch joints, gravity compensated."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from calnet_core.api import Robot, RobotParams, hookimpl

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for

LINKS = (0.45, 0.4)
SHOULDER_HEIGHT = 0.2
MIN_HEIGHT = 0.05


class Arm3D(Robot):
    """Yaw, shoulder and elbow joints; reach 0.85 m around a shoulder 0.2 m above the floor."""

    name = "arm3d"
    episode_state = ()  # its episode state is the physics (qpos, qvel), saved with it
    Params = RobotParams
    planar = False
    joints = ("yaw", "shoulder", "elbow")
    home_qpos = (0.0, -0.6, 1.4)
    default_goal = (0.3, 0.4, 0.4)
    force_gear = (3.0, 4.0, 2.0)
    view_extent = 0.9
    ee_radius = 0.035
    view_center = (0.0, 0.0, 0.25)

    def reach_radius(self) -> float:
        return 2.0 * sum(LINKS)

    def sample_configs(self, rng: np.random.Generator, n: int) -> np.ndarray:
        # configurations whose end effector would go below the floor are not initial states
        configs = super().sample_configs(rng, 3 * n)
        _yaw, pitch, elbow = configs.T
        height = SHOULDER_HEIGHT - LINKS[0] * np.sin(pitch) - LINKS[1] * np.sin(pitch + elbow)
        elbow_height = SHOULDER_HEIGHT - LINKS[0] * np.sin(pitch)
        ok = (height > MIN_HEIGHT) & (elbow_height > MIN_HEIGHT)
        return configs[ok][:n]

    def mjcf(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False  # joint ranges below are in radians
        base = spec.worldbody.add_body(name="base", pos=[0, 0, 0])
        pillar = base.add_geom(
            name="pillar",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.06, SHOULDER_HEIGHT / 2, 0],
            pos=[0, 0, SHOULDER_HEIGHT / 2],
            rgba=[0.3, 0.3, 0.35, 1],
        )
        pillar.contype = 0
        pillar.conaffinity = 0
        turret = base.add_body(name="turret", pos=[0, 0, SHOULDER_HEIGHT], gravcomp=1.0)
        turret.add_joint(
            name="yaw",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            damping=0.3,
            range=[-math.pi, math.pi],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=0.01,
        )
        turret.add_geom(name="turret", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], mass=0.3, rgba=[0.3, 0.3, 0.35, 1])
        upper = turret.add_body(name="upper", gravcomp=1.0)
        # about +y a positive angle lowers the link: the range is mostly negative (raised)
        upper.add_joint(
            name="shoulder",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],
            damping=0.3,
            range=[-1.5, 0.4],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=0.01,
        )
        upper.add_geom(
            name="upper",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, 0, 0, LINKS[0], 0, 0],
            size=[0.025, 0, 0],
            mass=0.5,
            rgba=[0.35, 0.55, 0.85, 1],
        )
        fore = upper.add_body(name="fore", pos=[LINKS[0], 0, 0], gravcomp=1.0)
        fore.add_joint(
            name="elbow",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],
            damping=0.2,
            range=[-2.6, 2.6],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=0.01,
        )
        fore.add_geom(
            name="fore",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, 0, 0, LINKS[1], 0, 0],
            size=[0.02, 0, 0],
            mass=0.4,
            rgba=[0.35, 0.55, 0.85, 1],
        )
        fore.add_geom(
            name="fingertip",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=[LINKS[1], 0, 0],
            size=[self.ee_radius, 0, 0],
            mass=0.05,
            rgba=[0.95, 0.4, 0.7, 1],
        )
        fore.add_site(name="ee", pos=[LINKS[1], 0, 0])
        return spec  # actuators and state sensors: Robot.build adds them


@hookimpl
def calnet_register_robots(register):
    register(Arm3D)
