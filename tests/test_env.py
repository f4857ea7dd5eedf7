"""Every robot x attribute combination composes, steps and passes Gymnasium's checker; the batch
semantics (reward terms, autoreset, random level, seeding) hold."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import ROBOTS, TASKS, random_actions
from gymnasium.utils.env_checker import check_env

from calnet_core import BatchEnv, CalnetEnv, simple_task
from calnet_core.tasks.compose import compose
from calnet_core.tasks.task import AttributeSpec, TaskSpec
from calnet_core.util.errors import InvalidParamsError


@pytest.mark.parametrize("control", ["position", "force"])
@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("robot", ROBOTS)
def test_every_combination_passes_check_env(robot, task, control):
    env = CalnetEnv(robot=robot, attributes=TASKS[task], control=control, render_mode="rgb_array", width=64, height=64)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # as Gymnasium's own MuJoCo envs
        check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {a.id for a in env.task_spec.attributes}
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert np.isclose(reward, sum(v for k, v in info.items() if k.startswith("reward_")))
        if terminated or truncated:
            env.reset()
    env.close()


def test_registered_ids_make_envs_and_vector_envs():
    env = gym.make("calnet/Arm3D-Door-v0", control="force")
    assert env.unwrapped.task_spec.control == "force"
    venv = gym.make_vec("calnet/Ball2D-TwoObstacles-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = venv.reset(seed=0)
    assert obs["obstacle_1"].shape == (3, 13)
    assert venv.observation_space.contains(obs)
    obs, reward, term, trunc, info = venv.step(venv.action_space.sample())
    assert reward.shape == (3,) and venv.observation_space.contains(obs)
    spec = simple_task("arm2d", "reaching", "speed_limit")
    env = gym.make("calnet/Task-v0", task=spec)
    assert set(env.reset(seed=1)[0]) == {"reaching", "speed_limit"}


def _collision_task(robot):
    """Obstacles at the home position, so that contacts certainly happen."""
    return TaskSpec(
        robot=robot,
        random_level=0.0,
        max_episode_steps=30,
        attributes=[
            AttributeSpec(name="reaching", params={"shaping": 1.0}),
            AttributeSpec(
                name="obstacle", params={"placement": "fixed", "position": (0.0, 0.0, 0.0), "proximity_penalty": 0.5}
            ),  # moved below
            AttributeSpec(name="door"),
            AttributeSpec(name="speed_limit", params={"base": 0.05, "amplitude": 0.0}),
            AttributeSpec(name="force_disturbance"),
        ],
    )


@pytest.mark.parametrize("robot", ROBOTS)
def test_reward_is_the_sum_of_its_terms_for_every_attribute(robot):
    env = BatchEnv(_collision_task(robot), num_envs=16, seed=3)
    # put the obstacle on the end effector's home position: collisions must occur
    obstacle = env.attributes[1]
    home = env.robot.home_ee()
    obstacle.params = obstacle.params.model_copy(update={"position": tuple(home)})
    env.reset(seed=3)
    seen = {name: False for name in env.reward_term_names}
    for obs, reward, terminated, truncated, info in random_actions(env, 60):
        terms = info["reward_terms"]
        assert set(terms) <= set(env.reward_term_names)
        np.testing.assert_allclose(reward, sum(terms.values()), rtol=0, atol=1e-12)
        for name, value in terms.items():
            seen[name] |= bool(np.any(value != 0))
    # every term that can be non-zero was, so the check above is not vacuous
    assert seen["obstacle/collision"] and seen["obstacle/proximity"] and seen["speed_limit/over_limit"]
    assert seen["reaching/shaping"]
    assert set(env.reward_term_names) == {
        "reaching/success",
        "reaching/shaping",
        "obstacle/collision",
        "obstacle/proximity",
        "door/hit",
        "speed_limit/over_limit",
    }


def test_obstacle_is_rigid_and_collisions_are_flagged():
    spec = TaskSpec(
        robot="ball2d",
        control="force",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching"),
            AttributeSpec(name="obstacle", params={"placement": "fixed", "position": (-0.3, -0.6, 0.0), "radius": 0.1}),
        ],
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    env.reset()
    hits = 0
    for _ in range(80):  # push the ball (home -0.6, -0.6) along +x into the obstacle
        _, reward, _, _, info = env.step(np.tile([1.0, 0.0], (2, 1)))
        hits += info["violation"]["obstacle"].sum()
        assert np.all(env.robot.ee_pos[:, 0] < -0.3 - 0.1)  # never passes through it
    assert hits > 0


def test_a_phantom_obstacle_is_observed_but_not_there():
    spec = TaskSpec(
        robot="ball2d",
        control="force",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching"),
            AttributeSpec(
                name="obstacle",
                params={"placement": "fixed", "position": (-0.3, -0.6, 0.0), "radius": 0.1, "solid": False, "terminate_on_collision": True},
            ),
        ],
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    obs, _ = env.reset()
    assert np.allclose(obs["obstacle"][:, 8:10], [-0.3, -0.6])  # its state is the solid one's
    for _ in range(80):  # the same push as above: the ball goes through, untouched and unpenalized
        _, reward, terminated, _, info = env.step(np.tile([1.0, 0.0], (2, 1)))
        assert not info["violation"]["obstacle"].any() and not terminated.any()
        assert np.all(info["reward_terms"]["obstacle/collision"] == 0)
    assert np.all(env.robot.ee_pos[:, 0] > -0.3 + 0.1)


@pytest.mark.parametrize("robot", ["arm2d", "arm3d"])
def test_an_obstacle_never_starts_on_the_arm(robot):
    """Placed on the end effector's way, the obstacle keeps clear of every link at the start, not
    only of the end effector (40% of arm2d's episodes started with a link inside it)."""
    spec = TaskSpec(robot=robot, control="position", attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="obstacle")])
    env = BatchEnv(spec, num_envs=200, seed=3)
    env.reset(seed=3)
    _, _, _, _, info = env.step(np.zeros((200, env.robot.nu)))  # hold still: any contact was there from the start
    assert not info["violation"]["obstacle"].any()


def test_obstacle_presence_puts_it_aside_in_that_fraction_of_episodes():
    def aside(presence):
        spec = TaskSpec(
            robot="ball2d",
            control="position",
            attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="obstacle", params={"presence": presence})],
        )
        env = BatchEnv(spec, num_envs=400, seed=0)
        obs, _ = env.reset(seed=0)
        return np.all(np.isclose(obs["obstacle"][:, 8:10], obs["reaching"][:, 8:10]), axis=1).mean()  # at the goal, off the plane

    never, half, always = aside(1.0), aside(0.5), aside(0.0)
    assert always == 1.0 and never < 0.1
    assert 0.4 < half < 0.6 + never


def test_an_obstacle_that_sees_the_target_observes_it_relative_to_the_robot():
    spec = TaskSpec(
        robot="ball2d",
        control="position",
        attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="obstacle", params={"sees_target": True})],
    )
    env = BatchEnv(spec, num_envs=3, seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        assert obs["obstacle"].shape == (3, 15)
        np.testing.assert_allclose(obs["obstacle"][:, 13:15], obs["reaching"][:, 8:10] - obs["reaching"][:, 4:6], atol=1e-6)
        obs, *_ = env.step(np.ones((3, 2)))


def test_the_proximity_penalty_watches_every_link_of_an_arm():
    # arm2d at home: the upper arm points along -y from the base; the obstacle sits 0.025 m beside
    # it, far from the end effector
    spec = TaskSpec(
        robot="arm2d",
        control="position",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching"),
            AttributeSpec(
                name="obstacle",
                params={
                    "placement": "fixed",
                    "position": (0.2, -0.25, 0.0),
                    "radius": 0.15,
                    "proximity_penalty": 1.0,
                    "proximity_margin": 0.1,
                },
            ),
        ],
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    env.reset(seed=0)
    assert np.linalg.norm(env.robot.ee_pos[:, :2] - [0.2, -0.25], axis=1).min() > 0.3
    _, _, _, _, info = env.step(np.zeros((2, 2)))
    assert not info["violation"]["obstacle"].any()
    np.testing.assert_allclose(info["reward_terms"]["obstacle/proximity"], -(1 - 0.025 / 0.1), atol=0.02)


def test_the_obstacle_margin_penalizes_and_ends_a_near_miss_but_is_no_violation():
    # the same arm2d as above, its upper arm 0.025 m from the obstacle: inside a margin of 0.05,
    # outside one of 0.02
    def first_step(margin):
        spec = TaskSpec(
            robot="arm2d",
            control="position",
            random_level=0.0,
            attributes=[
                AttributeSpec(name="reaching"),
                AttributeSpec(
                    name="obstacle",
                    params={
                        "placement": "fixed",
                        "position": (0.2, -0.25, 0.0),
                        "radius": 0.15,
                        "margin": margin,
                        "terminate_on_collision": True,
                    },
                ),
            ],
        )
        env = BatchEnv(spec, num_envs=2, seed=0)
        env.reset(seed=0)
        return env.step(np.zeros((2, 2)))

    _, _, terminated, _, info = first_step(0.05)
    assert terminated.all() and not info["violation"]["obstacle"].any()
    np.testing.assert_array_equal(info["reward_terms"]["obstacle/collision"], -1.0)
    _, _, terminated, _, info = first_step(0.02)
    assert not terminated.any() and not info["reward_terms"]["obstacle/collision"].any()


def _arm2d_feasible(q0, goal, centre, radius=0.15, touch=0.085, cells=121):
    """An independent check: arm2d's joint space on a grid, flood-filled from the start."""
    q1, q2 = np.meshgrid(np.linspace(-np.pi, np.pi, cells), np.linspace(-2.7, 2.7, cells), indexing="ij")
    elbow = np.stack([0.5 * np.cos(q1), 0.5 * np.sin(q1)], -1)
    ee = elbow + np.stack([0.4 * np.cos(q1 + q2), 0.4 * np.sin(q1 + q2)], -1)

    def seg(a, b):
        ab, ap = b - a, centre - a
        t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
        return np.linalg.norm(a + t[..., None] * ab - centre, axis=-1)

    free = (
        (seg(np.zeros_like(elbow), elbow) > radius + 0.025)
        & (seg(elbow, ee) > radius + 0.025)
        & (np.linalg.norm(ee - centre, axis=-1) > radius + 0.035)
    )
    target = free & (np.linalg.norm(ee - goal, axis=-1) < touch)
    i = (round((q0[0] + np.pi) / (2 * np.pi) * (cells - 1)), round((q0[1] + 2.7) / 5.4 * (cells - 1)))
    reach = np.zeros_like(free)
    reach[i] = free[i]
    while True:
        grown = reach.copy()
        grown[1:] |= reach[:-1]
        grown[:-1] |= reach[1:]
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown &= free
        if (grown & target).any() or (grown == reach).all():
            return bool((grown & target).any())
        reach = grown


def test_a_solvable_obstacle_leaves_the_arm_a_way_to_the_target():
    def feasible_fraction(solvable):
        spec = TaskSpec(
            robot="arm2d",
            control="position",
            attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="obstacle", params={"solvable": solvable})],
        )
        env = BatchEnv(spec, num_envs=60, seed=5)
        obs, _ = env.reset(seed=5)
        placed = [k for k in range(60) if not np.allclose(obs["obstacle"][k, 8:10], obs["reaching"][k, 8:10])]
        return np.mean([_arm2d_feasible(obs["reaching"][k, 0:2], obs["reaching"][k, 8:10], obs["obstacle"][k, 8:10]) for k in placed]), len(
            placed
        )

    unchecked, _ = feasible_fraction(False)
    checked, placed = feasible_fraction(True)
    assert unchecked < 0.85 and checked >= 0.95 and placed >= 30, (unchecked, checked, placed)


def test_an_obstacle_that_sees_the_nearest_part_of_the_arm():
    # arm2d at home: the upper arm along -y from the base (radius 0.025); the obstacle 0.2 m beside it
    spec = TaskSpec(
        robot="arm2d",
        control="position",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching"),
            AttributeSpec(
                name="obstacle", params={"placement": "fixed", "position": (0.2, -0.25, 0.0), "radius": 0.15, "sees_nearest": True}
            ),
        ],
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["obstacle"][:, 13:15], [[0.175, 0.0]] * 2, atol=1e-3)  # from the link's surface
    np.testing.assert_allclose(obs["obstacle"][:, 15], 0.025, atol=1e-3)  # the gap between surfaces


def test_a_door_that_sees_the_nearest_part_of_the_arm():
    # arm2d at home: the upper arm along -y from the base (radius 0.025); the door's box (half
    # size 0.16) around a target at (0.25, -0.25), 0.09 m beside the arm's axis, the end effector
    # farther off at (0.37, -0.64)
    spec = TaskSpec(
        robot="arm2d",
        control="position",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching", params={"target": (0.25, -0.25, 0.0)}),
            AttributeSpec(name="door", params={"sees_nearest": True}),
        ],
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    obs, _ = env.reset(seed=0)
    assert obs["door"].shape == (2, 17)
    np.testing.assert_allclose(obs["door"][:, 14:16], [[0.225, 0.0]] * 2, atol=1e-3)  # from the link's surface
    np.testing.assert_allclose(obs["door"][:, 16], 0.065, atol=1e-3)  # from there to the box


@pytest.mark.parametrize("robot_wide", [False, True])
def test_the_door_margin_can_watch_an_arms_links(robot_wide):
    # arm2d held at home; a box of half size 0.3 around (0.25, -0.25) holds part of the upper arm
    # but not the end effector (0.37, -0.64); open for the first 1.5 s, the margin from 0.1 s on
    spec = TaskSpec(
        robot="arm2d",
        control="position",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching", params={"target": (0.25, -0.25, 0.0)}),
            AttributeSpec(name="door", params={"half_size": 0.3, "randomize_phase": False, "margin": 1.4, "margin_robot": robot_wide}),
        ],
    )
    env = BatchEnv(spec, num_envs=1, seed=0)
    env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(np.zeros((1, 2)))
    assert 0.1 < env.sim.time[0] < 1.5 and not info["violation"]["door"].any()
    assert info["reward_terms"]["door/hit"][0] == (-1.0 if robot_wide else 0.0)


def test_door_blocks_the_target_until_it_opens():
    spec = TaskSpec(
        robot="ball2d",
        random_level=0.0,
        max_episode_steps=400,
        attributes=[
            AttributeSpec(name="reaching", params={"target": (-0.2, -0.6, 0.0)}),
            AttributeSpec(name="door", params={"randomize_phase": False, "period": 6.0, "open_duration": 1.0}),
        ],
    )
    env = BatchEnv(spec, num_envs=1, seed=0)
    obs, _ = env.reset()
    # phase 0: open for t < 1 s; push the ball toward the target from t = 1.2 s on
    door = env.attributes[1]
    for _ in range(30):
        obs, *_ = env.step(np.zeros((1, 2)))
    assert obs["door"][0, -2] == 0.0  # closed
    hit = reached_while_closed = False
    for _ in range(200):  # the door opens again at t = 6 s
        t_before = env.sim.time[0]
        obs, reward, terminated, _, info = env.step(np.array([[1.0, 0.0]]))
        hit |= bool(info["violation"]["door"][0])
        if terminated[0]:
            reached_while_closed = not door.params.open_duration > (t_before % door.params.period)
            break
    assert hit
    assert terminated[0] and not reached_while_closed  # reached only once the door opened


@pytest.mark.parametrize("clear_start", [True, False])
def test_a_door_never_starts_closed_on_the_robot(clear_start):
    # the target 0.1 m from the ball's start: the ball starts inside the door's box
    home = BatchEnv(TaskSpec(robot="ball2d", attributes=[AttributeSpec(name="reaching")]), num_envs=1).robot.home_ee()
    spec = TaskSpec(
        robot="ball2d",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching", params={"target": tuple(home + np.array([0.1, 0.0, 0.0]))}),
            AttributeSpec(name="door", params={"clear_start": clear_start}),
        ],
    )
    env = BatchEnv(spec, num_envs=64, seed=0)
    obs, _ = env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros((64, 2)))
    if clear_start:  # every door just opened: 1.5 s to go
        np.testing.assert_array_equal(obs["door"][:, -2], 1.0)
        np.testing.assert_allclose(obs["door"][:, -1], 1.5)
        assert not info["violation"]["door"].any()
    else:  # closed on the ball in about 5 / 8 of the episodes: a hit at the first step
        assert 0.4 < info["violation"]["door"].mean() < 0.85
        np.testing.assert_array_equal(info["violation"]["door"], obs["door"][:, -2] == 0.0)


@pytest.mark.parametrize("margin", [0.0, 0.9])
def test_door_margin_penalizes_being_inside_as_it_is_about_to_close(margin):
    spec = TaskSpec(
        robot="ball2d",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching", params={"target": (-0.2, -0.6, 0.0)}),
            AttributeSpec(name="door", params={"randomize_phase": False, "period": 6.0, "open_duration": 1.0, "margin": margin}),
        ],
    )
    env = BatchEnv(spec, num_envs=1, seed=0)
    env.autoreset = False
    env.reset()
    inside_steps = 0
    for _ in range(100):  # open for t < 1 s, the margin window from 0.1 s: drive straight in
        _, _, terminated, _, info = env.step(np.array([[1.0, 0.0]]))
        inside = abs(env.robot.ee_pos[0, 0] + 0.2) < 0.16
        window = 1.0 - margin < env.sim.time[0] < 1.0
        assert not info["violation"]["door"][0]  # open all the way: never a violation
        assert bool(info["reward_terms"]["door/hit"][0] < 0) == (margin > 0 and inside and window)
        inside_steps += inside and 0.1 < env.sim.time[0] < 1.0  # the window of margin 0.9
        if terminated[0]:
            break
    assert terminated[0] and inside_steps > 0
    with pytest.raises(InvalidParamsError, match="margin must be shorter than open_duration"):
        compose(
            TaskSpec(
                robot="ball2d",
                attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="door", params={"open_duration": 1.0, "margin": 1.0})],
            )
        )


def test_speed_limit_flags_fast_motion():
    spec = TaskSpec(
        robot="ball2d",
        control="force",
        random_level=0.0,
        attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="speed_limit", params={"base": 0.3, "amplitude": 0.1})],
    )
    env = BatchEnv(spec, num_envs=2, seed=0)
    env.reset()
    _, _, _, _, info = env.step(np.zeros((2, 2)))
    assert not info["violation"]["speed_limit"].any()
    for _ in range(15):
        _, _, _, _, info = env.step(np.tile([1.0, 1.0], (2, 1)))
    assert info["violation"]["speed_limit"].all()
    assert (info["reward_terms"]["speed_limit/over_limit"] < 0).all()


def test_speed_limit_margin_penalizes_below_the_limit_without_a_violation():
    spec = TaskSpec(
        robot="ball2d",
        control="force",
        random_level=0.0,
        attributes=[
            AttributeSpec(name="reaching"),
            AttributeSpec(name="speed_limit", params={"base": 0.5, "amplitude": 0.0, "margin": 0.3}),
        ],
    )
    env = BatchEnv(spec, num_envs=1, seed=0)
    env.reset()
    seen_inside_margin = False
    for _ in range(40):
        _, _, _, _, info = env.step(np.array([[0.3, 0.0]]))
        speed = float(np.linalg.norm(env.robot.ee_vel[0]))
        penalty = float(info["reward_terms"]["speed_limit/over_limit"][0])
        assert bool(info["violation"]["speed_limit"][0]) == (speed > 0.5)
        assert (penalty < 0) == (speed > 0.2)
        seen_inside_margin |= 0.2 < speed <= 0.5
    assert seen_inside_margin
    with pytest.raises(InvalidParamsError, match="margin must be below the lowest limit"):
        compose(
            TaskSpec(
                robot="ball2d",
                attributes=[
                    AttributeSpec(name="reaching"),
                    AttributeSpec(name="speed_limit", params={"base": 0.5, "amplitude": 0.2, "margin": 0.3}),
                ],
            )
        )


def test_force_disturbance_pushes_the_robot():
    spec = TaskSpec(
        robot="arm2d",
        control="force",
        random_level=0.0,
        attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="force_disturbance", params={"amplitude": 1.0})],
    )
    env = BatchEnv(spec, num_envs=4, seed=0)
    obs, _ = env.reset()
    q0 = env.robot.qpos.copy()
    for _ in range(10):
        obs, *_ = env.step(np.zeros((4, 2)))
    assert np.abs(env.robot.qfrc_applied).max() > 0
    np.testing.assert_allclose(obs["force_disturbance"][:, -2:] * env.robot.force_gear, env.robot.qfrc_applied, rtol=1e-5)
    assert np.abs(env.robot.qpos - q0).max() > 1e-3  # zero action, yet it moved


@pytest.mark.parametrize("robot", ROBOTS)
def test_random_level_controls_the_spread_of_initial_states(robot):
    env = BatchEnv(simple_task(robot, "reaching", random_level=0.0), num_envs=64, seed=0)
    env.reset()
    home = env.robot.home_ee()
    np.testing.assert_allclose(env.sim.start, np.broadcast_to(home, (64, 3)), atol=1e-9)
    env.set_random_level(0.1)
    env.reset()
    radius = 0.1 * env.robot.reach_radius()
    spread_small = np.linalg.norm(env.sim.start - home, axis=1)
    assert spread_small.max() <= radius + 1e-9 and spread_small.max() > 0
    env.set_random_level(1.0)
    env.reset()
    assert np.linalg.norm(env.sim.start - home, axis=1).max() > 3 * spread_small.max()
    env.set_random_level(0.05, init_mode="reverse")  # reverse curriculum: around the target, not on it
    env.reset()
    to_goal = np.linalg.norm(env.sim.start - env.sim.goal, axis=1)
    clearance = env.attributes[0].goal_clearance()
    assert to_goal.min() > clearance  # no start already touches the target (a 1-step "success")
    assert to_goal.max() <= max(0.05 * env.robot.reach_radius(), to_goal.min()) + 1e-9
    _, _, terminated, _, info = env.step(np.zeros((64, env.robot.nu)))
    assert not info["success"].any()  # standing still, nothing is reached
    env.set_random_level(0.5, init_mode="reverse")
    env.reset()
    to_goal = np.linalg.norm(env.sim.start - env.sim.goal, axis=1)
    assert to_goal.min() > clearance and to_goal.max() <= 0.5 * env.robot.reach_radius() + 1e-9
    with pytest.raises(ValueError):
        env.set_random_level(1.5)


def test_autoreset_keeps_final_observation_and_truncates():
    env = BatchEnv(simple_task("ball2d", "reaching", max_episode_steps=5, random_level=0.0), num_envs=3, seed=0)
    env.reset()
    for i in range(5):
        obs, reward, terminated, truncated, info = env.step(np.zeros((3, 2)))
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all()
    np.testing.assert_array_equal(env.sim.steps, 0)
    # the returned observation is the new episode's, the final one is the old episode's last
    np.testing.assert_allclose(obs["reaching"][:, 4:6], np.tile(env.robot.home_ee()[:2], (3, 1)))
    obs, _, _, truncated, _ = env.step(np.zeros((3, 2)))
    assert not truncated.any()


def test_success_terminates_and_is_flagged():
    spec = TaskSpec(robot="ball2d", random_level=0.0, attributes=[AttributeSpec(name="reaching", params={"target": (-0.45, -0.6, 0.0)})])
    env = BatchEnv(spec, num_envs=1, seed=0)
    env.reset()
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(np.array([[1.0, 0.0]]))
        if terminated[0]:
            break
    assert terminated[0] and info["success"][0] and reward[0] == 10.0
    assert info["_final_obs"][0]


def test_same_seed_same_rollout():
    def rollout(seed):
        env = BatchEnv(simple_task("arm3d", "reaching", "obstacle", "force_disturbance"), num_envs=4, seed=seed)
        obs, _ = env.reset()
        out = [obs["obstacle"]]
        for obs, *_ in random_actions(env, 30, seed=seed):
            out.append(obs["obstacle"])
        return np.stack(out)

    np.testing.assert_array_equal(rollout(7), rollout(7))
    assert not np.array_equal(rollout(7), rollout(8))


def test_action_shape_is_checked():
    env = BatchEnv(simple_task("ball2d", "reaching"), num_envs=2)
    env.reset()
    with pytest.raises(ValueError, match=r"expected \(2, 2\), found \(2, 3\)"):
        env.step(np.zeros((2, 3)))


def test_render_shows_the_task():
    spec = simple_task("ball2d", "reaching", "obstacle", random_level=0.3)
    env = BatchEnv(spec, num_envs=1, seed=0)
    env.reset()
    image = env.render(0, 96, 96)
    assert image.shape == (96, 96, 3) and image.dtype == np.uint8
    r, g, b = (image[..., i].astype(int) for i in range(3))
    assert ((g - r > 60) & (g - b > 60)).sum() > 5  # the green target
    assert ((r - g > 80) & (r - b > 80)).sum() > 5  # the red obstacle
    env.close()


@pytest.mark.parametrize("level", [0.0, 0.01, 0.3, 1.0])
def test_initial_states_around_home_take_the_same_pick_as_the_general_rule(level):
    """Around home the distances are computed once; the pick is the general rule's, draw for draw."""
    env = BatchEnv(simple_task("arm2d", "reaching"), num_envs=5, seed=0)
    robot = env.robot
    home = np.broadcast_to(robot.home_ee(), (5, 3))
    fast = robot.initial_qpos(np.random.default_rng(7), level, home)
    nudged = home + np.array([1e-12, 0.0, 0.0])  # not exactly home: the general rule, same distances to 1e-12
    general = robot.initial_qpos(np.random.default_rng(7), level, nudged)
    np.testing.assert_array_equal(fast, general)


def test_way_placement_is_the_same_at_every_random_level():
    """Fig. 7's obstacle: placed on the way from home to the target whatever the start, never aside."""
    spec = {"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": "obstacle", "params": {"placement": "way"}}]}
    placed = []
    for level in (0.05, 0.5, 1.0):
        env = BatchEnv(TaskSpec.from_dict({**spec, "random_level": level}), num_envs=32, seed=4)
        env.reset(seed=4)
        placed.append(env.attributes[1].pos.copy())
        assert (env.attributes[1].pos[:, 2] < 1.0).all()  # never moved aside (z + 10)
    np.testing.assert_array_equal(placed[0], placed[1])
    np.testing.assert_array_equal(placed[0], placed[2])


def _all_attributes_env(seed=0):
    from calnet_core import BatchEnv, TaskSpec

    names = ["obstacle", "door", "speed_limit", "force_disturbance"]
    attributes = [{"name": "reaching", "params": {"shaping": 2.0}}] + [{"name": n} for n in names]  # shaping: last_distance counts
    return BatchEnv(TaskSpec.from_dict({"robot": "ball2d", "attributes": attributes}), 6, seed=seed)


def _run(env, steps, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, (env.num_envs, env.robot.nu)))
        out.append(({k: v.copy() for k, v in obs.items()}, reward.copy(), terminated.copy(), truncated.copy()))
    return out


def _same(a, b):
    for (oa, ra, ta, ua), (ob, rb, tb, ub) in zip(a, b, strict=True):
        assert all(np.array_equal(oa[k], ob[k]) for k in oa) and np.array_equal(ra, rb)
        assert np.array_equal(ta, tb) and np.array_equal(ua, ub)


def _started(steps):
    """An env with every attribute, ``steps`` random steps into its episodes."""
    env = _all_attributes_env()
    env.reset(seed=3)
    _run(env, steps, seed=2)
    return env


def _steps_on_as(env, arrays, facts, steps):
    """A new env, built as ``env`` was (a resume does) and reset elsewhere, given the snapshot
    ``arrays, facts``, steps on as ``env`` does, bit for bit."""
    expected = _run(env, steps)
    other = _all_attributes_env()
    other.reset(seed=11)
    other.set_state(arrays, facts)
    _same(_run(other, steps), expected)


def test_a_restored_env_steps_on_bit_identically_with_every_attribute():
    """The declared episode state (episode_state) and the physics are the whole state: an env
    restored from a snapshot steps as the original does, through episode ends."""
    env = _started(150)
    arrays, facts = env.get_state()
    assert "attribute.door.phase" in arrays and "attribute.door.all_ids" not in arrays  # declared, not reflected
    _steps_on_as(env, arrays, facts, 250)


def test_a_snapshot_made_by_reflection_still_restores(monkeypatch):
    """Checkpoints written before the plugins declared episode_state hold every per-env array
    (views and constants too); they restore what is declared and ignore the rest."""
    env = _started(120)
    with monkeypatch.context() as m:
        for attribute in env.attributes:
            m.setattr(type(attribute), "episode_state", None)
        arrays, facts = env.get_state()
    arrays.update({f"robot.{k}": getattr(env.robot, k).copy() for k in ("qpos", "qvel", "ctrl", "qfrc_applied")})  # as they were saved
    assert "attribute.door.all_ids" in arrays
    _steps_on_as(env, arrays, facts, 200)


def test_an_episode_state_that_is_not_there_is_refused_naming_the_plugin(monkeypatch):
    from calnet_core import PluginError

    door = type(_all_attributes_env().attributes[2])
    monkeypatch.setattr(door, "episode_state", ("phase", "nothing_here"))
    with pytest.raises(PluginError, match=r"attribute instance 'door'.*episode_state names 'nothing_here', expected a writable numpy"):
        _all_attributes_env()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seed": -1}, r"seed must be a whole number from 0 to 2\*\*63 - 1, or None, found -1"),
        ({"num_envs": 2.5}, r"num_envs must be between 1 and \d+ \(a whole number\), found 2.5"),
        ({"num_envs": True}, r"num_envs must be between 1 .* found True"),
        ({"nthread": -5}, r"nthread must be a whole number of threads >= 0 \(0: every core\), found -5"),
    ],
)
def test_bad_environment_arguments_are_one_line_calnet_errors(kwargs, message):
    from calnet_core.util.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        BatchEnv(simple_task("ball2d", "reaching"), **{"num_envs": 2, **kwargs})


def test_a_bogus_init_mode_and_complex_actions_are_refused():
    from calnet_core.util.errors import ActionError, ConfigError

    env = BatchEnv(simple_task("ball2d", "reaching"), num_envs=2, seed=0)
    with pytest.raises(ConfigError, match="init_mode must be one of curriculum, reverse, found 'bogus'"):
        env.set_random_level(0.5, "bogus")
    assert env.sim.init_mode == "curriculum"  # nothing changed
    env.reset(seed=0)
    with pytest.raises(ActionError, match="finite real numbers, found complex values"):
        env.step(np.zeros((2, 2)) + 1j)
