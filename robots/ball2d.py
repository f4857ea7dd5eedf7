"""ball2d: a ball that moves in the x-y plane on two slide joints."""

from __future__ import annotations

import mujoco

from calnet_core.api import Robot, RobotParams, hookimpl

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for

HALF_EXTENT = 1.0


class Ball2D(Robot):
    """A 5 cm ball in a 2 m x 2 m square, driven by position servos or forces on x and y."""

    name = "ball2d"
    episode_state = ()  # its episode state is the physics (qpos, qvel), saved with it
    Params = RobotParams
    planar = True
    joints = ("x", "y")
    home_qpos = (-0.6, -0.6)
    default_goal = (0.6, 0.6, 0.0)
    force_gear = (5.0, 5.0)
    view_extent = 1.05
    ee_radius = 0.05

    def reach_radius(self) -> float:
        return 2.0 * HALF_EXTENT  # from the home corner a circle this big covers the square

    def mjcf(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False  # joint ranges below are in radians
        base = spec.worldbody.add_body(name="base", pos=[0, 0, self.plane_z])
        for joint, axis in zip(self.joints, ([1, 0, 0], [0, 1, 0]), strict=True):
            base.add_joint(
                name=joint,
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=axis,
                damping=2.0,
                range=[-HALF_EXTENT, HALF_EXTENT],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            )
        base.add_geom(name="ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[self.ee_radius, 0, 0], mass=1.0, rgba=[0.95, 0.4, 0.7, 1])
        base.add_site(name="ee")
        return spec  # actuators and state sensors: Robot.build adds them


@hookimpl
def calnet_register_robots(register):
    register(Ball2D)
