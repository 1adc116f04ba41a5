"""YAML configuration files: unreadable, invalid or non-mapping files are ConfigErrors."""

import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.planner import PlannerOptions
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.evaluation.experiment import EvaluationOptions


def test_mapping_and_empty_file(tmp_path):
    good = tmp_path / 'good.yaml'
    good.write_text('a: 1\nb: [1, 2]\n')
    assert load_yaml_mapping(good, 'thing') == {'a': 1, 'b': [1, 2]}
    empty = tmp_path / 'empty.yaml'
    empty.write_text('')
    assert load_yaml_mapping(empty, 'thing') == {}


@pytest.mark.parametrize('text, match', [
    ('a: [1, 2\n', 'not valid YAML'),
    ('- 1\n- 2\n', 'must hold a mapping'),
    ('just a string\n', 'must hold a mapping'),
])
def test_bad_files(tmp_path, text, match):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_yaml_mapping(bad, 'thing')


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match='cannot read thing'):
        load_yaml_mapping(tmp_path / 'missing.yaml', 'thing')


@pytest.mark.parametrize('loader', [Scene.load, PlannerOptions.load, BodyModel.load,
                                    EvaluationOptions.load])
def test_every_loader_reports_invalid_yaml(tmp_path, loader):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('grid: {origin: [0, 0\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        loader(bad)
