"""The batched environment: N copies of one composed task, stepped at once by mujoco.batch.

Observations are per attribute instance (the paper's s_0, s_1, ...): a dict from instance id to an
(n, k) float32 array, each the agent state followed by the attribute's own fields. The reward is
the sum of named per-attribute terms, returned in ``info["reward_terms"]``.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, get_args

import gymnasium as gym
import mujoco
import numpy as np
from mujoco import batch as mjbatch

from calnet_core.api.attribute import AttributeStep
from calnet_core.api.robot import InitMode, StateField
from calnet_core.api.sim import Sim
from calnet_core.tasks import ranges
from calnet_core.tasks.compose import ComposedTask, compose
from calnet_core.tasks.registry import Registry, get_registry
from calnet_core.tasks.snapshot import check_episode_state, object_arrays, rng_state, set_object_arrays, set_rng_state
from calnet_core.tasks.task import TaskSpec
from calnet_core.util.checks import MAX_ENVS
from calnet_core.util.errors import ActionError, CalnetError, ConfigError, ModuleFileError, PluginError
from calnet_core.util.keys import under

OBS_BOUND = np.inf
log = logging.getLogger("calnet.env")
mujoco_log = logging.getLogger("calnet.mujoco")
_seen_warnings: set[str] = set()
_warnings_lock = threading.Lock()


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings go to Python logging: each kind once at WARNING, repeats at DEBUG."""
    kind = message.split(" Time =")[0]
    with _warnings_lock:
        first = kind not in _seen_warnings
        _seen_warnings.add(kind)
    mujoco_log.log(logging.WARNING if first else logging.DEBUG, "MuJoCo: %s", message)


def route_mujoco_log() -> None:
    """Send MuJoCo's warnings to the ``calnet.mujoco`` logger instead of the console and a
    MUJOCO_LOG.TXT in the working directory (unless the application installed its own handler)."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_mujoco_warning)
        config = mujoco.MjLogConfig.get()
        config.logto_file = False
        config.logto_console = False
        config.set()


def _describe_instance(attribute: Any, registry: Registry | None) -> str:
    provider = (registry or get_registry()).provider_of(type(attribute))
    by = f", plugin {provider.plugin!r} from {provider.distribution}" if provider is not None else ""
    return f"attribute instance {attribute.instance!r} ({attribute.name}{by})"


def _physics_fields(batch: mjbatch.Batch) -> list[str]:
    """MuJoCo's state fields (mj_getState's mjSTATE_FULLPHYSICS and the rest), those this model has."""
    fields = getattr(mjbatch, "_STATE_FIELDS", None) or [
        "time",
        "qpos",
        "qvel",
        "act",
        "history",
        "qacc_warmstart",
        "ctrl",
        "qfrc_applied",
        "xfrc_applied",
        "eq_active",
        "mocap_pos",
        "mocap_quat",
        "userdata",
        "plugin_state",
        "plastic",
    ]
    out = []
    for name in fields:
        try:
            if batch.bind(name).size:
                out.append(name)
        except (KeyError, ValueError, AttributeError):
            continue
    return out


class _Blame:
    """``with env._blame(attribute, hook):`` turns a plugin's exception into a PluginError naming
    the plugin (a class, not a generator: the env enters several at every step)."""

    __slots__ = ("hook", "who")

    def __init__(self, who: str, hook: str):
        self.who, self.hook = who, hook

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: Any) -> bool:
        if exc is None or isinstance(exc, CalnetError) or not isinstance(exc, Exception):
            return False
        raise PluginError(f"{self.who}: {self.hook} raised {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from exc


def as_actions(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a float64 array of ``shape``, or an ActionError saying what was wrong."""
    if action is None:
        raise ActionError(f"expected an action array of shape {shape} of finite numbers, found None")
    try:
        if np.asarray(action).dtype.kind == "c":
            raise ActionError(f"expected an action array of shape {shape} of finite real numbers, found complex values")
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ActionError):
            raise
        raise ActionError(f"expected an action array of shape {shape} of finite numbers, found {type(action).__name__} ({exc})") from exc
    if array.shape != shape:
        raise ActionError(f"action shape mismatch: expected {shape}, found {array.shape}")
    if not np.isfinite(array).all():
        where = np.argwhere(~np.isfinite(array))[0]
        raise ActionError(f"expected finite actions, found {array[tuple(where)]} at index {tuple(int(i) for i in where)}")
    return array


def _check_seed(seed: Any) -> None:
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63):
        raise ConfigError(f"seed must be a whole number from 0 to 2**63 - 1, or None, found {seed!r}")


class BatchEnv:
    """N environments of one task. ``step`` takes an (n, nu) action in [-1, 1].

    With ``autoreset=True`` an environment that terminates or truncates is reset within the same
    step: the returned observation is the new episode's first, and the last one of the finished
    episode is in ``info["final_obs"]`` (valid where ``info["_final_obs"]``), so that a learner can
    bootstrap its value at truncation.
    """

    def __init__(
        self,
        task: TaskSpec | ComposedTask,
        num_envs: int = 1,
        seed: int | None = None,
        nthread: int = 0,
        autoreset: bool = True,
        registry: Registry | None = None,
    ):
        self.task = task if isinstance(task, ComposedTask) else compose(task, registry)
        self.spec: TaskSpec = self.task.spec
        self.robot = self.task.robot
        self.attributes = self.task.attributes
        self.model = self.task.model
        self.num_envs = num_envs
        self.autoreset = autoreset
        self.max_episode_steps = self.spec.max_episode_steps
        # persistent: each simulation keeps its MjData, so a step that ends at the velocity
        # stage leaves positions and sensors current at no extra cost
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or not 1 <= num_envs <= MAX_ENVS:
            raise ConfigError(f"num_envs must be between 1 and {MAX_ENVS} (a whole number), found {num_envs!r}")
        if isinstance(nthread, bool) or not isinstance(nthread, (int, np.integer)) or nthread < 0:
            raise ConfigError(f"nthread must be a whole number of threads >= 0 (0: every core), found {nthread!r}")
        _check_seed(seed)
        route_mujoco_log()
        self.batch = mjbatch.Batch(self.model, num_envs, nthread=nthread, persistent=True)
        self._time, self._qpos, self._qvel = (self.batch.bind(f) for f in ("time", "qpos", "qvel"))
        self.sim = Sim(
            self.model,
            self.batch,
            self.robot,
            np.random.default_rng(seed),
            dt=self.spec.control_dt,
            substeps=self.spec.substeps,
            random_level=self.spec.random_level,
            init_mode=self.spec.init_mode,
        )
        self._who = {a.instance: _describe_instance(a, registry) for a in self.attributes}
        self._checked_observe = self._checked_step = False
        self.robot.bind(self.sim)
        check_episode_state(self.robot, num_envs, f"robot {self.robot.name!r}")
        for attribute in self.attributes:
            ranges.start_values(attribute, num_envs)
            with self._blame(attribute, "bind"):
                attribute.bind(self.sim)
            check_episode_state(attribute, num_envs, self._who[attribute.instance])
        self.ids = [a.instance for a in self.attributes]
        self.state_fields: dict[str, list[StateField]] = {a.instance: self.robot.state_fields() + a.state_fields() for a in self.attributes}
        self.observation_spaces = {
            i: gym.spaces.Box(-OBS_BOUND, OBS_BOUND, (sum(f.size for f in fields),), np.float32) for i, fields in self.state_fields.items()
        }
        self.observation_space = gym.spaces.Dict(self.observation_spaces)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.robot.nu,), np.float32)
        self.reward_term_names = [f"{a.instance}/{t}" for a in self.attributes for t in a.reward_terms]
        self._renderer: mujoco.Renderer | None = None
        self._render_data: mujoco.MjData | None = None
        self._render_model: mujoco.MjModel | None = None

    # --- curriculum -------------------------------------------------------------------------
    @property
    def random_level(self) -> float:
        return self.sim.random_level

    def set_random_level(self, level: float, init_mode: InitMode | None = None) -> None:
        """Change Algorithm 1's random level; it applies from each environment's next reset."""
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"random level must be in [0, 1], found {level}")
        if init_mode is not None and init_mode not in get_args(InitMode):
            raise ConfigError(f"init_mode must be one of {', '.join(get_args(InitMode))}, found {init_mode!r}")
        self.sim.random_level = float(level)
        if init_mode is not None:
            self.sim.init_mode = init_mode

    # --- episodes ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        _check_seed(seed)
        if seed is not None:
            self.sim.rng = np.random.default_rng(seed)
        self._reset_ids(np.arange(self.num_envs))
        return self._observe(), {}

    def _reset_ids(self, ids: np.ndarray) -> None:
        sim, robot = self.sim, self.robot
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        sim.steps[ids] = 0
        base, *others = self.attributes
        sim.goal[ids] = np.nan  # the base attribute sets it: checked below
        ranges.draw(base, sim.rng, ids)
        with self._blame(base, "initialize_episode"):
            base.initialize_episode(sim, ids)  # sets sim.goal, which reverse curriculum centers on
        unset = int((~np.isfinite(sim.goal[ids]).all(axis=1)).sum())
        if unset:
            raise PluginError(
                f"{self._who[base.instance]}: a base attribute's initialize_episode must set sim.goal of every environment "
                f"it resets, found {unset} of {len(ids)} not set (or not finite)"
            )
        reverse = sim.init_mode == "reverse"
        centers = sim.goal[ids] if reverse else np.broadcast_to(robot.home_ee(), (len(ids), 3))
        clear = 1.05 * base.goal_clearance() if reverse else 0.0  # a reverse start does not touch the target
        robot.qpos[ids] = robot.initial_qpos(sim.rng, sim.random_level, centers, clear)
        robot.qvel[ids] = 0.0
        self.batch.forward(ids)
        sim.start[ids] = robot.ee_pos[ids]
        for attribute in others:
            ranges.draw(attribute, sim.rng, ids)  # this episode's parameters, then the hook that uses them
            with self._blame(attribute, "initialize_episode"):
                attribute.initialize_episode(sim, ids)  # the reset-time hook: ids as at t = 0
        if others:  # the hooks may have moved things; with none, the state is the one just forwarded
            self.batch.forward(ids)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        action = as_actions(action, (self.num_envs, self.robot.nu))
        sim = self.sim
        self.robot.apply_action(action)
        sim.clear_applied()  # forces last one step: attributes add this step's in before_step
        for attribute in self.attributes:
            with self._blame(attribute, "before_step"):
                attribute.before_step(sim)
        failed = np.zeros(self.num_envs, dtype=bool)
        try:
            self.batch.step(nstep=sim.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        except mjbatch.SimulationError as exc:  # those simulations kept their state; the others stepped
            failed[exc.ids] = True
        sim.steps += 1
        diverged = self._diverged(failed)

        reward = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        terms: dict[str, np.ndarray] = {}
        violation: dict[str, np.ndarray] = {}
        attr_info: dict[str, np.ndarray] = {}
        success = np.zeros(self.num_envs, dtype=bool)
        for attribute in self.attributes:
            with self._blame(attribute, "after_step"):
                out = attribute.after_step(sim)
            if not self._checked_step:
                self._check_step(attribute, out)
            for name, value in out.rewards.items():
                if not np.isfinite(value).all():
                    self._refuse_non_finite_reward(attribute, name, value, diverged)
                terms[f"{attribute.instance}/{name}"] = value
                reward += value
            if out.terminated is not None:
                terminated |= out.terminated
            if out.success is not None:
                success |= out.success
            if out.violation is not None:
                violation[attribute.instance] = out.violation
            for name, value in out.info.items():
                attr_info[f"{attribute.instance}/{name}"] = value
        if diverged.any():  # the state is MuJoCo's reset or garbage: end the episode, earn nothing
            terminated |= diverged
            success &= ~diverged
            reward[diverged] = 0.0
            terms = {k: np.where(diverged, 0.0, v) for k, v in terms.items()}  # new arrays: a plugin's stay as they are
        self._checked_step = True
        truncated = (sim.steps >= self.max_episode_steps) & ~terminated
        obs = self._observe(~diverged)
        info: dict[str, Any] = {
            "reward_terms": terms,
            "success": success,
            "violation": violation,
            "attribute_info": attr_info,
            "episode_step": sim.steps.copy(),
            "diverged": diverged,
        }
        done = terminated | truncated
        if self.autoreset and done.any():
            ids = np.flatnonzero(done)
            info["final_obs"] = {k: v.copy() for k, v in obs.items()}
            info["_final_obs"] = done
            self._reset_ids(ids)
            fresh = self._observe()
            for k in obs:
                obs[k][ids] = fresh[k][ids]
        return obs, reward, terminated, truncated, info

    def _diverged(self, failed: np.ndarray) -> np.ndarray:
        """Environments whose physics blew up in this step: MuJoCo raised, its state is not finite,
        or it reset itself after a "Nan, Inf or huge value" warning (its clock went back)."""
        expected = self.sim.steps * self.sim.substeps * self.model.opt.timestep
        diverged = failed | (self._time < expected - 0.5 * self.model.opt.timestep)
        if not (np.isfinite(self._qpos).all() and np.isfinite(self._qvel).all()):  # rows only when one is not
            diverged |= ~np.isfinite(self._qpos).all(axis=1) | ~np.isfinite(self._qvel).all(axis=1)
        if diverged.any():
            log.warning(
                "the simulation diverged in %d of %d environments (%s); their episodes end, with info['diverged'] set",
                int(diverged.sum()),
                self.num_envs,
                ", ".join(str(i) for i in np.flatnonzero(diverged)[:5]),
            )
        return diverged

    def presence(self) -> dict[str, np.ndarray]:
        """Of each instance that can be absent from an episode (``Attribute.present``), whether it is
        in each environment's current one: what ``Cascade.act`` takes as ``present``."""
        out = {}
        for attribute in self.attributes:
            with self._blame(attribute, "present"):
                here = attribute.present(self.sim)
            if here is not None:
                out[attribute.instance] = np.array(here, dtype=bool).reshape(self.num_envs)
        return out

    def _observe(self, healthy: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Every instance's s_i. An attribute's own part must be finite (in float32) in the
        environments whose physics did not diverge (``healthy``; default all): else a PluginError
        names the plugin, the state field and the environment."""
        agent = self.robot.agent_state()
        width = agent.shape[1]
        out = {}
        for attribute in self.attributes:
            with self._blame(attribute, "observe"):
                own = attribute.observe(self.sim)
            if not self._checked_observe:
                self._check_observe(attribute, own)
            state = (np.concatenate([agent, own], axis=1) if own.shape[1] else agent).astype(np.float32)
            if own.shape[1] and not np.isfinite(state[:, width:]).all():
                self._refuse_non_finite(attribute, state[:, width:], healthy)
            out[attribute.instance] = state
        self._checked_observe = True
        return out

    def _refuse_non_finite_reward(self, attribute: Any, term: str, value: np.ndarray, diverged: np.ndarray) -> None:
        bad = ~np.isfinite(np.asarray(value, dtype=float)) & ~diverged
        if bad.any():
            env = int(np.flatnonzero(bad)[0])
            raise PluginError(
                f"{self._who[attribute.instance]}: after_step's reward term {term!r} must be finite, "
                f"found {value[env]} in environment {env}"
            )

    def _refuse_non_finite(self, attribute: Any, own: np.ndarray, healthy: np.ndarray | None) -> None:
        bad = ~np.isfinite(own)
        if healthy is not None:
            bad &= healthy[:, None]
        if not bad.any():
            return  # only where the physics diverged: that episode ends, its state is not the plugin's
        env, column = (int(i) for i in np.argwhere(bad)[0])
        field, start = "?", 0
        for f in attribute.state_fields():
            if column < start + f.size:
                field = f.name
                break
            start += f.size
        raise PluginError(
            f"{self._who[attribute.instance]}: observe must return finite numbers (in float32), found "
            f"{own[env, column]} in state field {field!r} of environment {env}"
        )

    # --- plugin contracts -----------------------------------------------------------------
    def _blame(self, attribute: Any, hook: str) -> _Blame:
        """An exception inside a plugin's hook names the instance, the plugin and its distribution."""
        return _Blame(self._who[attribute.instance], hook)

    def _check_observe(self, attribute: Any, own: Any) -> None:
        width = sum(f.size for f in attribute.state_fields())
        shape = getattr(own, "shape", None)
        if not isinstance(own, np.ndarray) or shape != (self.num_envs, width):
            raise PluginError(
                f"{self._who[attribute.instance]}: observe must return an array of shape "
                f"({self.num_envs}, {width}) as its state_fields() declare, found "
                f"{shape if shape is not None else type(own).__name__}"
            )

    def _check_step(self, attribute: Any, out: Any) -> None:
        who, n = self._who[attribute.instance], self.num_envs
        if not isinstance(out, AttributeStep):
            raise PluginError(f"{who}: after_step must return an AttributeStep, found {type(out).__name__}")
        undeclared = sorted(set(out.rewards) - set(attribute.reward_terms))
        if undeclared:
            raise PluginError(
                f"{who}: after_step returned reward terms {undeclared} that reward_terms does not "
                f"declare (declared: {list(attribute.reward_terms)})"
            )
        if (out.violation is not None) != bool(attribute.has_violation):
            found = "a violation" if out.violation is not None else "none"
            raise PluginError(
                f"{who}: has_violation is {attribute.has_violation} but after_step returned {found}; "
                "declare has_violation = True for an attribute whose requirement can be broken"
            )
        arrays = {f"rewards[{k!r}]": v for k, v in out.rewards.items()}
        arrays.update({k: getattr(out, k) for k in ("terminated", "success", "violation") if getattr(out, k) is not None})
        for name, value in arrays.items():
            if getattr(value, "shape", None) != (n,):
                raise PluginError(
                    f"{who}: after_step's {name} must have shape ({n},), found {getattr(value, 'shape', type(value).__name__)}"
                )

    # --- saving and restoring (resumable training) -------------------------------------
    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Everything that decides what the next steps return: the physics state of every
        simulation, the episode clocks and facts, the robot's and attributes' per-episode arrays,
        and the random generator. ``set_state`` puts it back, bit for bit."""
        n, sim = self.num_envs, self.sim
        arrays: dict[str, np.ndarray] = {f"physics.{f}": self.batch.bind(f).copy() for f in _physics_fields(self.batch)}
        arrays.update({"sim.steps": sim.steps.copy(), "sim.goal": sim.goal.copy(), "sim.start": sim.start.copy()})
        arrays.update({f"robot.{k}": v for k, v in object_arrays(self.robot, n).items()})
        for attribute in self.attributes:
            arrays.update({f"attribute.{attribute.instance}.{k}": v for k, v in object_arrays(attribute, n).items()})
            arrays.update({f"values.{attribute.instance}.{k}": v.copy() for k, v in attribute.values.items()})
        arrays.update({f"model.{f}": v.copy() for f in sorted(mjbatch.MODEL_FIELDS) if (v := self.batch.expanded(f)) is not None})
        facts = {
            "rng": rng_state(sim.rng),
            "random_level": sim.random_level,
            "init_mode": sim.init_mode,
            "num_envs": n,
            "instances": self.ids,
        }
        return arrays, facts

    def set_state(self, arrays: dict[str, np.ndarray], facts: dict[str, Any]) -> None:
        if facts.get("num_envs") != self.num_envs or facts.get("instances") != self.ids:
            raise ModuleFileError(
                f"the saved environments do not fit: expected {self.num_envs} environments of "
                f"{self.ids}, found {facts.get('num_envs')} of {facts.get('instances')}"
            )
        sim = self.sim
        for name, value in under(arrays, "physics.").items():
            self.batch.bind(name)[...] = value
        sim.steps[...], sim.goal[...], sim.start[...] = arrays["sim.steps"], arrays["sim.goal"], arrays["sim.start"]
        set_object_arrays(self.robot, under(arrays, "robot."), "robot")
        for attribute in self.attributes:
            set_object_arrays(attribute, under(arrays, f"attribute.{attribute.instance}."), attribute.instance)
            for name, value in under(arrays, f"values.{attribute.instance}.").items():
                if name not in attribute.values:
                    raise ModuleFileError(f"the saved environments draw {attribute.instance}.{name}, which this task does not range over")
                attribute.values[name][...] = value
        for name, value in under(arrays, "model.").items():  # per-environment model fields (a geom's drawn size)
            self.batch.expand(name)[...] = value
        set_rng_state(sim.rng, facts["rng"])
        sim.random_level, sim.init_mode = float(facts["random_level"]), facts["init_mode"]
        self.batch.forward(np.arange(self.num_envs))  # derived quantities (positions, sensors) of that state

    # --- rendering --------------------------------------------------------------------------
    def render(self, env_index: int = 0, width: int = 480, height: int = 480, shadows: bool = False) -> np.ndarray:
        """An RGB image (height, width, 3) of one environment, from the task's camera."""
        # the environment's own model: its per-environment fields (a geom's drawn size) written in
        self._render_model = self.batch.get_model(env_index, self._render_model)
        if self._renderer is None or self._renderer.width != width or self._renderer.height != height:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = mujoco.Renderer(self._render_model, height, width)
        data = self.batch.get_data(env_index, self._render_data)
        self._render_data = data
        mujoco.mj_forward(self._render_model, data)
        self._renderer.update_scene(data, camera="view")
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
