"""The predictor slot: one list of names, one interface for a predictor that learns online."""
from __future__ import annotations

import pytest

from companion import cli, config
from companion.predictors import MODEL_FILE_PREDICTORS, PREDICTOR_NAMES, ZeroPredictor, make_predictor
from reservoir import registry
from reservoir.predictor import OnlineLearner, Predictor


def test_the_predictor_names_come_from_the_registry_alone():
    assert PREDICTOR_NAMES == ("none",) + registry.PREDICTOR_NAMES == ("none",) + tuple(registry.REGISTRY)
    assert cli.PREDICTORS == list(PREDICTOR_NAMES) and isinstance(cli.PREDICTORS, list)  # harness.cli adds to it
    assert config.SCHEMA["predictor"]["name"].choices == PREDICTOR_NAMES
    run = next(a for a in cli.build_parser()._subparsers._group_actions[0].choices["run"]._actions
               if a.dest == "predictor")
    assert tuple(run.choices) == PREDICTOR_NAMES
    assert MODEL_FILE_PREDICTORS == ("prc", "prc-laser")
    with pytest.raises(ValueError, match="unknown predictor 'lstm'; known: prc, prc-laser"):
        registry.make_predictor("lstm")


@pytest.mark.parametrize("name", [n for n in registry.available_predictors() if n != "reservoirpy-esn"])
def test_every_available_name_builds_its_predictor(name):
    pred = registry.make_predictor(name)
    assert isinstance(pred, Predictor) and pred.name == name
    assert pred.gate_feedforward  # a learner's feedforward is gated by its skill


def test_only_the_reservoir_predictors_learn_online():
    prc = make_predictor("prc")
    assert isinstance(prc, OnlineLearner) and prc.reservoir.mode == "map"
    assert make_predictor("prc-laser").reservoir.mode == "laser"
    assert not isinstance(make_predictor("esn"), OnlineLearner)
    zero = make_predictor("none")
    assert isinstance(zero, ZeroPredictor) and not isinstance(zero, OnlineLearner)
    assert zero.gate_feedforward is False  # nothing to gate
    with pytest.raises(TypeError):
        type("Half", (OnlineLearner,), {})()  # the interface is abstract: all of it, or none
