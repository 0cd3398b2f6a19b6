"""The settings dataclasses: JSON round trips, profiles and their errors, config files."""

import json

import pytest

from mfpose.config import (
    PROFILES,
    CollectConfig,
    LabelerConfig,
    PipelineConfig,
    RegressorConfig,
    SegmenterConfig,
    read_config_file,
)

STAGE_CONFIGS = (LabelerConfig, SegmenterConfig, RegressorConfig)


@pytest.mark.parametrize("cls", STAGE_CONFIGS)
@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_survives_a_json_round_trip(cls, profile):
    cfg = cls.for_profile(profile)
    back = cls.from_json(json.loads(json.dumps(cfg.to_json())))
    assert back == cfg and back.profile == profile
    # JSON has no tuples: they come back as the declared tuples, not lists
    assert all(type(getattr(back, k)) is type(getattr(cfg, k)) for k in cfg.to_json())


def test_collect_and_pipeline_configs_round_trip():
    c = CollectConfig(objects=["mug"], image_size=(60, 107), split_fractions=(0.5, 0.25, 0.25))
    assert CollectConfig.from_json(json.loads(json.dumps(c.to_json()))) == c
    p = PipelineConfig(profile="tiny", setting="mol", object="all", regressor={"iterations": 3})
    assert PipelineConfig.from_json(json.loads(json.dumps(p.to_json()))) == p


@pytest.mark.parametrize("cls", STAGE_CONFIGS)
def test_profiles_take_overrides_ignore_none_and_refuse_unknown_names(cls):
    base = cls.for_profile("tiny")
    assert cls.for_profile("tiny", iterations=7).iterations == 7
    assert cls.for_profile("tiny", iterations=None) == base  # a flag not given changes nothing
    with pytest.raises(ValueError, match=f"{cls.__name__} has no setting 'iteration'"):
        cls.for_profile("tiny", iteration=7)
    with pytest.raises(ValueError, match=f"unknown {cls.KIND} profile 'huge'; choose from tiny, cpu, thesis"):
        cls.for_profile("huge")


def test_from_json_ignores_settings_it_does_not_know():
    # a config saved by another version of mfpose still loads
    d = {**RegressorConfig.for_profile("cpu").to_json(), "retired_setting": 1}
    assert RegressorConfig.from_json(d) == RegressorConfig.for_profile("cpu")


def test_pipeline_config_refuses_unknown_settings_by_name():
    with pytest.raises(ValueError, match="run.toml: unknown setting 'lossx'"):
        PipelineConfig.from_json({"lossx": "mse+mse"}, "run.toml")


def test_model_key_holds_exactly_the_model_fields():
    cfg = SegmenterConfig.for_profile("tiny", object="mug")
    assert set(cfg.model_key()) == set(SegmenterConfig.MODEL_FIELDS)
    assert cfg.model_key() == SegmenterConfig.for_profile("tiny", object="mug", iterations=99).model_key()
    assert cfg.model_key() != SegmenterConfig.for_profile("tiny", object="remote").model_key()


def test_a_labeler_backbone_override_brings_its_sharp_cam_cut():
    assert LabelerConfig.for_profile("cpu", backbone="vgg16").backbone_end == "conv5_3_hires"
    assert LabelerConfig.for_profile("thesis", backbone="efficientnet_lite0").backbone_end == "stride16"
    assert LabelerConfig.for_profile("cpu", backbone="vgg16", backbone_end="pool4").backbone_end == "pool4"


@pytest.mark.parametrize(
    "suffix, text",
    [
        (".toml", "profile = 'tiny'\n[regressor]\niterations = 3\n"),
        (".yaml", "profile: tiny\nregressor:\n  iterations: 3\n"),
        (".json", '{"profile": "tiny", "regressor": {"iterations": 3}}'),
    ],
)
def test_config_files_in_every_format_give_the_same_settings(tmp_path, suffix, text):
    path = tmp_path / f"run{suffix}"
    path.write_text(text)
    assert read_config_file(path) == {"profile": "tiny", "regressor": {"iterations": 3}}


def test_a_broken_config_file_is_named_in_one_sentence(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("profile = \n")
    with pytest.raises(ValueError, match=r"run.toml: cannot be parsed \(TOMLDecodeError"):
        read_config_file(path)
    with pytest.raises(ValueError, match="config file not found"):
        read_config_file(tmp_path / "missing.toml")


def test_a_hand_built_labeler_config_trains_past_the_small_object_plateau():
    # 300 cached steps left the remote's classifier at loss ln 2; the cpu profile and the class agree on more
    assert LabelerConfig().iterations == LabelerConfig.for_profile("cpu").iterations >= 1000
    assert LabelerConfig().cam_threshold == 0.35  # the Algorithm 1 defaults stay the thesis' constants
