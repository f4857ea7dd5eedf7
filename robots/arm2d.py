"""arm2d: a planar two-link arm with hinge joints about z."""

from __future__ import annotations

import math

import mujoco

from calnet_core.api import Robot, RobotParams, hookimpl

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for

LINKS = (0.5, 0.4)


class Arm2D(Robot):
    """A two-link arm in the x-y plane, base at the origin; reach 0.9 m."""

    name = "arm2d"
    episode_state = ()  # its episode state is the physics (qpos, qvel), saved with it
    Params = RobotParams
    planar = True
    joints = ("shoulder", "elbow")
    home_qpos = (-math.pi / 2, 1.2)
    default_goal = (0.1, 0.6, 0.0)
    force_gear = (2.0, 1.0)
    view_extent = 0.95
    ee_radius = 0.035

    def reach_radius(self) -> float:
        return 2.0 * sum(LINKS)

    def mjcf(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False  # joint ranges below are in radians
        base = spec.worldbody.add_body(name="base", pos=[0, 0, self.plane_z])
        pillar = base.add_geom(name="pillar", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.05, 0.03, 0], rgba=[0.3, 0.3, 0.35, 1])
        pillar.contype = 0
        pillar.conaffinity = 0
        parent = base
        ranges = ([-math.pi, math.pi], [-2.7, 2.7])
        for i, (joint, length, rng) in enumerate(zip(self.joints, LINKS, ranges, strict=True)):
            body = parent.add_body(name=f"link{i + 1}", pos=[0, 0, 0] if i == 0 else [LINKS[i - 1], 0, 0])
            body.add_joint(
                name=joint,
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=[0, 0, 1],
                damping=0.2,
                range=rng,
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                armature=0.01,
            )
            body.add_geom(
                name=f"link{i + 1}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=[0, 0, 0, length, 0, 0],
                size=[0.025, 0, 0],
                mass=0.5,
                rgba=[0.35, 0.55, 0.85, 1],
            )
            parent = body
        parent.add_geom(
            name="fingertip",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=[LINKS[-1], 0, 0],
            size=[self.ee_radius, 0, 0],
            mass=0.05,
            rgba=[0.95, 0.4, 0.7, 1],
        )
        parent.add_site(name="ee", pos=[LINKS[-1], 0, 0])
        return spec  # actuators and state sensors: Robot.build adds them


@hookimpl
def calnet_register_robots(register):
    register(Arm2D)
