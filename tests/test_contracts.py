"""Plugin contracts are checked where they can be: each bad plugin here is built and refused with a
PluginError that names it (and its distribution), while the other plugins keep working."""

import numpy as np
import pytest
from pydantic import Field
from typer.testing import CliRunner

from calnet_core import Attribute, AttributeParams, AttributeStep, BatchEnv, StateField, hookimpl
from calnet_core.errors import PluginError, UnknownNameError
from calnet_core.registry import load_registry
from calnet_core.task import TaskSpec


def _plugin(*classes):
    class Plugin:
        @hookimpl
        def calnet_register_attributes(self, register):
            for cls in classes:
                register(cls)
    return Plugin()


def _env(name, registry, n=3):
    spec = TaskSpec.from_dict({"robot": "ball2d", "attributes": [{"name": "reaching"}, {"name": name}]})
    env = BatchEnv(spec, num_envs=n, seed=0, registry=registry)
    return env


class BadDefaultParams(AttributeParams):
    radius: float = Field(-0.1, gt=0)


class BadDefault(Attribute):
    name = "bad_default"
    Params = BadDefaultParams


def test_a_params_default_that_breaks_its_constraint_is_refused_at_registration():
    registry = load_registry(extra_plugins=[("bad_default", _plugin(BadDefault))])
    assert "bad_default" not in registry.attributes and "obstacle" in registry.attributes
    (broken,) = [b for b in registry.broken if b.plugin == "bad_default"]
    assert "breaks its own constraint" in broken.error and "radius" in broken.error


class WrongWidth(Attribute):
    name = "wrong_width"

    def state_fields(self):
        return [StateField("one", 1)]

    def observe(self, sim):
        return np.zeros((sim.n, 5))


class UndeclaredTerm(Attribute):
    name = "undeclared_term"
    reward_terms = ("declared",)

    def after_step(self, sim):
        return AttributeStep(rewards={"declared": np.zeros(sim.n), "other": np.zeros(sim.n)})


class HiddenViolation(Attribute):
    name = "hidden_violation"

    def after_step(self, sim):
        return AttributeStep(rewards={}, violation=np.ones(sim.n, dtype=bool))


class WrongShape(Attribute):
    name = "wrong_shape"
    reward_terms = ("r",)

    def after_step(self, sim):
        return AttributeStep(rewards={"r": np.zeros(sim.n + 1)})


class Crashes(Attribute):
    name = "crashes"

    def after_step(self, sim):
        raise ZeroDivisionError("division by zero")


@pytest.mark.parametrize("cls, when, message", [
    (WrongWidth, "reset", r"observe must return an array of shape \(3, 1\) as its state_fields\(\) declare, found \(3, 5\)"),
    (UndeclaredTerm, "step", r"reward terms \['other'\] that reward_terms does not declare"),
    (HiddenViolation, "step", "has_violation is False but after_step returned a violation"),
    (WrongShape, "step", r"rewards\['r'\] must have shape \(3,\), found \(4,\)"),
    (Crashes, "step", "after_step raised ZeroDivisionError: division by zero"),
])
def test_run_time_contracts_name_the_instance_and_the_plugin(cls, when, message):
    registry = load_registry(extra_plugins=[(cls.name, _plugin(cls))])
    env = _env(cls.name, registry)
    with pytest.raises(PluginError, match=message) as info:
        env.reset()
        if when == "step":
            env.step(np.zeros((3, 2)))
    text = str(info.value)
    assert f"attribute instance {cls.name!r} ({cls.name}, plugin {cls.name!r} from (in process))" in text
    assert "\n" not in text


class NoDocs(Attribute):
    name = "no_docs"


NoDocs.__doc__ = None


def test_calnet_plugins_lists_a_plugin_without_description_or_docstring(monkeypatch):
    from calnet_cli.main import app
    registry = load_registry(extra_plugins=[("no_docs", _plugin(NoDocs))])
    monkeypatch.setattr("calnet_core.registry._REGISTRY", registry)
    result = CliRunner().invoke(app, ["plugins", "--json"])
    assert result.exit_code == 0, result.output
    import json
    rows = {p["name"]: p for p in json.loads(result.stdout)["plugins"]}
    assert rows["no_docs"]["description"] == "" and {"reaching", "ball2d"} <= set(rows)


class FailsToLoad:
    @hookimpl
    def calnet_register_attributes(self, register):
        raise ImportError("No module named 'shapely'")


def test_unknown_attribute_errors_name_the_plugins_that_failed_to_load():
    registry = load_registry(extra_plugins=[("typo_wall", FailsToLoad())])
    with pytest.raises(UnknownNameError) as info:
        registry.attribute("typo_wall")
    text = str(info.value)
    assert "Plugins that failed to load" in text and "typo_wall ((in process)): ImportError" in text
    assert "shapely" in text and "\n" not in text
