import subprocess
import sys

import pytest

from codesign_ros.config import ConfigError, load_config


def test_defaults_are_the_papers_settings():
    cfg = load_config()
    assert (cfg.population_size, cfg.robots, cfg.survival_start,
            cfg.survival_end) == (25, 500, 0.6, 0.1)
    p = cfg.ppo
    assert (p.learning_rate, p.adam_eps, p.gamma, p.gae_lambda, p.clip_coef, p.ent_coef) == \
        (2.5e-4, 1e-5, 0.99, 0.95, 0.1, 0.01)
    assert (p.vf_coef, p.max_grad_norm, p.num_steps, p.update_epochs, p.num_minibatches,
            p.num_envs, p.num_updates, p.eval_interval) == (0.5, 0.5, 128, 4, 4, 4, 1000, 50)


def test_paper_config_gives_pusher_its_larger_budget():
    assert load_config("config/paper.yaml", task="Pusher-v1").budget == 700
    assert load_config("config/paper.yaml", task="Thrower-v0").budget == 500


@pytest.mark.parametrize("text, why", [
    ("task: Nowhere-v0\n", "unknown task 'Nowhere-v0'"),
    ("method: transformer\n", "unknown method 'transformer'"),
    ("populaton_size: 4\n", "unknown key.*populaton_size"),
    ("ppo:\n  lr: 3\n", "unknown key.*ppo.lr"),
    ("population_size: many\n", "population_size must be an integer"),
    ("ppo:\n  num_updates: 0\n", "num_updates must be >= 1"),
    ("ppo:\n  task_layer: fast\n", "ppo.task_layer must be one of"),
    ("survival_start: 1.5\n", "survival_start must lie in"),
    ("body_shape: [5]\n", "body_shape"),
    ("[1, 2]\n", "must hold a mapping"),
    ("task: [unclosed\n", "not valid YAML"),
    ("policy:\n  actor_head: columns\n", "policy.actor_head must be one of"),
    ("policy:\n  node_norm: batch\n", "policy.node_norm must be one of"),
    ("policy:\n  critic_head: rows\n", "policy.critic_head must be one of"),
    ("policy:\n  pooling: max\n", "policy.pooling must be one of"),
    ("policy:\n  gat_layers: 0\n", "policy.gat_layers must be an integer >= 1"),
    ("policy:\n  gat_layers: two\n", "policy.gat_layers must be an integer"),
    ("policy:\n  edge_messages: maybe\n", "policy.edge_messages must be true or false"),
])
def test_malformed_configs_name_the_problem(tmp_path, text, why):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=why):
        load_config(path)


def test_a_missing_config_file_is_reported():
    with pytest.raises(ConfigError, match="not found"):
        load_config("config/does-not-exist.yaml")


def test_cli_reports_a_bad_method_without_a_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "codesign_ros", "run", "--method", "nope",
                           "--config", "config/smoke.yaml", "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown method 'nope'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_an_invalid_body_is_rejected_by_the_env():
    from codesign_ros.envs import RobotEnv
    from codesign_ros.morphology import InvalidBodyError
    with pytest.raises(InvalidBodyError, match="no actuator"):
        RobotEnv("Thrower-v0", [[1, 1], [2, 2]])


def test_every_list_of_methods_is_the_one_in_policies():
    from pathlib import Path

    from codesign_ros.policies import METHODS
    from codesign_ros.schemas import load_schema
    for schema in ("job", "result_meta"):
        assert tuple(load_schema(schema)["properties"]["method"]["enum"]) == METHODS
    launch = (Path(__file__).resolve().parents[1] / "launch" / "codesign.launch.py").read_text()
    assert '"method": ("gat-local", "' + " | ".join(METHODS) + '")' in launch
