"""``rad2cli/rl/config.py``: RLConfig is frozen, its defaults are the documented ones, the
rule-label source follows the agents, and each bad value is one error naming its field."""

from __future__ import annotations

import dataclasses

import pytest

from rad2cli.config_files import field_docs
from rad2cli.errors import Rad2InputError
from rad2cli.rl.config import CREDITS, DISC_INITS, RATIOS, RULE_LABELS, RLConfig


def test_frozen_with_the_documented_defaults():
    cfg = RLConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.group_size = 8
    # docs/rl.md: G = 4 rollouts, M = 32 candidates, tau = 0.25, clip eps 0.2, 40 batches
    assert (cfg.group_size, cfg.candidates, cfg.temperature, cfg.clip_eps, cfg.batches, cfg.minutes) == \
        (4, 32, 0.25, 0.2, 40, None)
    assert (cfg.ratio, cfg.credit, cfg.disc_init, cfg.ogo) == ("selection", "rollout", "scorer", False)
    assert (DISC_INITS, RATIOS, RULE_LABELS, CREDITS) == (("head", "random", "scorer"), ("selection", "score"),
                                                         ("log", "cv"),
                                                         ("rollout", "interval", "to_go", "branch", "oracle", "oracle_gap"))


def test_every_field_has_a_docstring():
    docs = field_docs(RLConfig)
    missing = [f.name for f in dataclasses.fields(RLConfig) if not docs.get(f.name)]
    assert missing == []


def test_rule_labels_follow_the_agents_unless_given():
    assert RLConfig().labels == "log"
    assert RLConfig(agents="idm").labels == "cv"
    assert RLConfig(agents="log", rule_labels="cv").labels == "cv"


def test_minutes_alone_is_a_budget():
    assert RLConfig(batches=None, minutes=2.5).minutes == 2.5


@pytest.mark.parametrize("kw,field", [
    ({"group_size": 1}, "group_size"),
    ({"group_size": 8, "candidates": 4}, "candidates"),
    ({"clips_per_batch": 0}, "clips_per_batch"),
    ({"batches": None, "minutes": None}, "batches"),
    ({"batches": 0}, "batches"),
    ({"minutes": 0.0}, "minutes"),
    ({"ratio": "kl"}, "ratio"),
    ({"disc_encoder": "both"}, "disc_encoder"),
    ({"disc_init": "zeros"}, "disc_init"),
    ({"clip_eps": 1.0}, "clip_eps"),
    ({"dual_clip": 1.0}, "dual_clip"),
    ({"pg_max_age": -1}, "pg_max_age"),
    ({"rho_compress": 1.0}, "rho_compress"),
    ({"rho_extend": 1.0}, "rho_extend"),
    ({"reward_mix": "max"}, "reward_mix"),
    ({"explore": "greedy"}, "explore"),
    ({"temperature": 0.0}, "temperature"),
    ({"z_std_floor": -0.01}, "z_std_floor"),
    ({"filter_rel": -0.1}, "filter_rel"),
    ({"credit": "step"}, "credit"),
    ({"credit": "branch", "agents": "idm", "rule_labels": "cv"}, "credit"),
    ({"credit": "branch", "branch_group": 1}, "branch_group"),
    ({"credit": "branch", "branch_group": 33}, "branch_group"),
    ({"credit": "branch", "branch_decisions": 0}, "branch_decisions"),
    ({"credit": "branch", "branch_steps": 41}, "branch_steps"),
    ({"credit": "branch", "branch_objective": "all"}, "branch_objective"),
    ({"branch_objective": "group"}, "branch_objective"),
    ({"credit": "branch", "branch_objective": "group", "ratio": "score"}, "branch_objective"),
    ({"credit": "branch", "branch_objective": "group", "ratio_ref": "newest"}, "ratio_ref"),
    ({"credit": "branch", "ratio_ref": "proximal"}, "ratio_ref"),
    ({"ratio_ref": "proximal"}, "ratio_ref"),
    ({"eff_collision_penalty": -1.0}, "eff_collision_penalty"),
    ({"off_road": "penalise"}, "off_road"),
    ({"rule_mix": -1.0}, "rule_mix"),
    ({"rule_labels": "gt"}, "rule_labels"),
    ({"rule_labels": "log", "agents": "idm"}, "rule_labels"),
    ({"entropy_beta_max": 0.0}, "entropy_beta_max"),
    ({"grad_terms_every": -1}, "grad_terms_every"),
    ({"clips_per_task": 0}, "clips_per_task"),
    ({"buffer_batches": 0}, "buffer_batches"),
    ({"eval_every": 0}, "eval_every"),
])
def test_a_bad_value_names_its_field(kw, field):
    with pytest.raises(Rad2InputError) as e:
        RLConfig(**kw)
    assert e.value.field == field and str(e.value).endswith(f"(field {field})")
