"""TrainConfig from YAML data and KEY=VALUE settings: ``dtsbench train --config FILE --set KEY=VALUE``."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.errors import DtsbenchError
from dtsbench.training.config import FIELDS, TrainConfig, check, coerce, from_values, parse_settings, read_config_file

RECIPES = Path(__file__).resolve().parents[1] / "baselines" / "weights" / "recipes"


def test_later_values_override_earlier_ones_and_types_are_kept():
    cfg, where = from_values([("lr", 1e-3, "a.yaml"), ("lr", "1e-5", "--set lr=1e-5"), ("flip", False, "x"),
                              ("steps", None, "y"), ("class_weights", [1, 4, 10, 20], "z")])
    assert cfg.lr == 1e-5 and isinstance(cfg.lr, float) and cfg.flip is False and cfg.steps is None
    assert cfg.class_weights == "1.0,4.0,10.0,20.0"
    assert where == {"lr": "--set lr=1e-5", "flip": "x", "steps": "y", "class_weights": "z"}
    assert asdict(from_values([])[0]) == asdict(TrainConfig())


def test_settings_are_yaml_scalars():
    got = {k: v for k, v, _ in parse_settings(["weight_ema=0.996", "augment=false", "steps=null",
                                                "teacher=projection+vote", "seed=7"])}
    assert got == {"weight_ema": 0.996, "augment": False, "steps": None, "teacher": "projection+vote", "seed": 7}
    with pytest.raises(DtsbenchError, match="KEY=VALUE"):
        parse_settings(["lr"])


@pytest.mark.parametrize("key, value, words", [
    ("lrr", 1.0, "unknown key 'lrr'; known: view, preset"),
    ("epochs", 2.5, "epochs must be an integer, got 2.5"),
    ("epochs", True, "epochs must be an integer"),
    ("lr", "fast", "lr must be a number"),
    ("flip", "yes please", "flip must be true or false"),
    ("view", None, "view must be a string, got None"),
    ("steps", "ten", "steps must be an integer or null"),
])
def test_an_unknown_key_or_a_wrong_type_is_one_line_naming_it(key, value, words):
    with pytest.raises(DtsbenchError) as e:
        coerce(key, value, "--set X")
    msg = str(e.value)
    assert msg.startswith("--set X: ") and words in msg and "\n" not in msg


@settings(max_examples=50, deadline=None)
@given(st.sampled_from(FIELDS), st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False),
                                         st.text(max_size=8), st.lists(st.integers(), max_size=3)))
def test_any_value_is_taken_or_refused_in_one_line(key, value):
    try:
        got = coerce(key, value, "cfg.yaml")
    except DtsbenchError as exc:
        assert "\n" not in str(exc) and key in str(exc)
        return
    TrainConfig(**{key: got})


def test_a_config_file_names_itself_in_its_faults(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("lr: [1, 2\n")
    with pytest.raises(DtsbenchError, match=r"bad.yaml: not a YAML file \(line"):
        read_config_file(bad)
    bad.write_text("- lr\n- 3\n")
    with pytest.raises(DtsbenchError, match="bad.yaml: a config file is a mapping"):
        read_config_file(bad)
    with pytest.raises(DtsbenchError, match="no such config file"):
        read_config_file(tmp_path / "missing.yaml")
    (tmp_path / "empty.yaml").write_text("# nothing\n")
    assert read_config_file(tmp_path / "empty.yaml") == {}


def test_check_names_the_field_as_it_was_given():
    cfg, where = from_values([("weight_ema", 1.5, "run.yaml")])
    with pytest.raises(DtsbenchError, match=r"^run.yaml: weight_ema = 1.5 must be"):
        check(cfg, where)
    with pytest.raises(DtsbenchError, match="preset = 'nope' is not a preset; known: dblidarnet"):
        check(TrainConfig(preset="nope"))
    with pytest.raises(DtsbenchError, match="class_weights = 'heavy' is not one of"):
        check(TrainConfig(class_weights="heavy"))


@pytest.mark.parametrize("recipe", sorted(RECIPES.glob("*.yaml")), ids=lambda p: p.name)
def test_the_recipes_beside_the_weights_are_valid_configs(recipe):
    data = read_config_file(recipe)
    cfg, where = from_values([(k, v, recipe.name) for k, v in data.items()])
    check(cfg, where)
    if cfg.distill is not None:
        assert Path(cfg.distill).is_file()     # relative to the recipe's folder


def test_the_last_stage_recipe_is_the_shipped_weights_recorded_config():
    """The recipe file says what the shipped checkpoint's meta records of its last run (its paths
    aside: the recorded anchor path is the machine's own)."""
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt

    shipped = RECIPES.parent / "dblidarnet-sim-v2-real-kitti-tracking.pt"
    recorded = dict(ckpt.load(shipped)["meta"]["train_config"])
    cfg, _ = from_values([(k, v, k) for k, v in read_config_file(RECIPES / "sim-v2-real-finetune.yaml").items()])
    mine = asdict(cfg)
    assert Path(mine.pop("distill")).name == Path(recorded.pop("distill")).name
    recorded.pop("teacher_agree", None)            # a field of the code that trained it, always None
    assert mine == recorded


def test_the_cli_reads_a_config_file_and_settings_over_it(tmp_path, capsys, monkeypatch):
    """--config, then --set, then the options: the last one given wins; an unknown key is one line."""
    from dtsbench.cli import main
    from dtsbench.training import trainer

    seen = {}

    def fake_train(data, cfg, out, **kw):
        seen["cfg"] = cfg
        return {"history": [], "step": 0, "best_val_miou": 0.0}

    monkeypatch.setattr(trainer, "train_on_dataset", fake_train)
    conf = tmp_path / "run.yaml"
    conf.write_text("lr: 3.0e-4\nseed: 5\ndropout: 0.1\naugment: false\n")
    rc = main(["train", "--data", str(tmp_path), "--config", str(conf), "--set", "seed=6", "--set", "lr=2e-4",
               "--lr", "1e-4", "--out", str(tmp_path / "w.pt")])
    assert rc == 0
    cfg = seen["cfg"]
    assert (cfg.lr, cfg.seed, cfg.dropout, cfg.augment) == (1e-4, 6, 0.1, False)
    capsys.readouterr()
    assert main(["train", "--data", str(tmp_path), "--set", "learning_rate=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dtsbench: error: --set learning_rate=1: unknown key 'learning_rate'; known: view,")
    assert "\n" not in err
    conf.write_text("epochs: many\n")
    assert main(["train", "--data", str(tmp_path), "--config", str(conf)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"dtsbench: error: {conf}: epochs must be an integer, got 'many'"


def test_the_training_page_lists_every_field_with_its_default():
    import re

    import yaml

    page = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| `([^`]*)` \|", page, re.M))
    assert list(rows) == list(FIELDS)
    for name, shown in rows.items():
        assert yaml.safe_load(shown) == getattr(TrainConfig(), name), name
