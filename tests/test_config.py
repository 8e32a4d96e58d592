"""Typed configuration: the shipped params.yaml and every profile load; errors name the key."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
from defaults import committed_params
from pydantic import BaseModel

from pipeline.args.sections import TrainSection
from pipeline.train.engine import TrainArgs
from pipeline.train.losses import LossWeights
from pph.build import build_loss_weights, build_model_args, build_train_args
from pph.config import Config, ConfigError, as_dict, load_config, profile_overrides
from pph.data import build_hulls
from pph.tools.profile import command_for, hydra_value

ROOT = Path(__file__).resolve().parents[1]
PARAMS = committed_params()
PROFILES = sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml"))


def test_shipped_params_load():
    cfg = load_config(PARAMS)
    assert isinstance(cfg, Config)
    assert cfg.recursion_names() == ["r0", "r1", "r2", "r3"]
    assert 0 < cfg.data.labeled_fraction <= 1


@pytest.mark.parametrize("profile", ["default", *PROFILES])
def test_every_profile_loads(profile):
    cfg = load_config(PARAMS, profile=profile)
    for key, value in profile_overrides(profile, ROOT / "profiles"):
        node = cfg
        for part in key.split("."):
            node = getattr(node, part)
        expected = (
            float(value) if isinstance(node, float) and not isinstance(value, bool) else value
        )
        assert node == expected, key


def test_tiny_profile_is_smaller():
    tiny, default = load_config(PARAMS, profile="tiny"), load_config(PARAMS)
    assert tiny.data.n_train_per_category < default.data.n_train_per_category
    assert tiny.train.epochs < default.train.epochs


def test_overrides_are_typed():
    cfg = load_config(
        PARAMS, ["train.epochs=3", "data.categories=[car,chair]", "search.sigma=0.02"]
    )
    assert cfg.train.epochs == 3 and cfg.data.categories == ["car", "chair"]
    assert cfg.search.sigma == pytest.approx(0.02)


@pytest.mark.parametrize(
    ("override", "fragment"),
    [
        ("train.epoch=3", "unknown key train.epoch"),
        ("train.epochs=abc", "train.epochs: expected int"),
        ("data.source=imagenet", "data.source: expected 'synthetic' | 'pascal3d'"),
        ("filter.use_mc=maybe", "filter.use_mc: expected bool"),
        ("nosection.key=1", "unknown key nosection"),
        ("train.epochs", "expected section.key=value"),
    ],
)
def test_bad_overrides_name_the_key(override, fragment):
    with pytest.raises(ConfigError) as exc:
        load_config(PARAMS, [override])
    assert fragment in str(exc.value)
    assert "\n" not in str(exc.value)


def test_unknown_key_in_file_names_file_and_key(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text(PARAMS.read_text().replace("  lr: 0.001", "  lr: 0.001\n  lrr: 0.1"))
    with pytest.raises(ConfigError, match=r"params.yaml: unknown key train.lrr"):
        load_config(bad)


def _sections(cls: type = Config) -> list[type]:
    """``cls`` and every section model nested in it."""
    found = [cls]
    for info in cls.model_fields.values():
        for tp in (info.annotation, *typing.get_args(info.annotation)):
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                found += _sections(tp)
    return found


def test_params_yaml_is_the_only_source_of_defaults():
    sections = _sections(Config)
    assert len(sections) == 12  # Config, ten sections and RecursionSection
    for cls in sections:
        for name, info in cls.model_fields.items():
            assert info.is_required(), f"{cls.__name__}.{name}"


@pytest.mark.parametrize(
    ("line", "dotted"),
    [("  epochs: 20 ", "train.epochs"), ("    max_tilt: 10.0", "data.synth.max_tilt"),
     ("launcher: python", "launcher")],
)
def test_missing_key_names_file_and_key(tmp_path, line, dotted):
    text = PARAMS.read_text()
    kept = [row for row in text.splitlines() if not row.startswith(line)]
    assert len(kept) == len(text.splitlines()) - 1
    bad = tmp_path / "params.yaml"
    bad.write_text("\n".join(kept))
    with pytest.raises(ConfigError, match=rf"params.yaml: missing key {dotted} "):
        load_config(bad)


def test_model_args_come_from_the_model_section():
    cfg = load_config(PARAMS)
    hulls = build_hulls(cfg.data)
    model_args = as_dict(build_model_args(cfg, hulls))
    assert as_dict(cfg.model).items() <= model_args.items()
    # the checkpoints' model_args keep this key order (torch.save of the dict)
    assert list(model_args) == [
        "num_keypoints", "num_seg_classes", "image_size", "backbone", "backbone_weights",
        "freeze_backbone", "d_model", "n_heads", "n_encoder_layers", "n_decoder_layers",
        "dim_feedforward", "transformer_dropout", "seg_channels", "seg_dropout", "coordconv",
        "with_segmentation", "lifter_width", "lifter_layers", "shape_basis", "context_dim",
        "lifter_input_scale", "n_canonical_rotations", "inplane_augment_angle",
        "detach_lifter_input", "inplane_equivariance", "canonical_rotation_angle",
    ]
    assert (model_args["num_keypoints"], model_args["num_seg_classes"]) == (
        hulls.num_keypoints, hulls.num_classes)
    assert model_args["image_size"] == cfg.data.image_size and model_args["with_segmentation"]
    full = load_config(PARAMS, ["data.labeled_fraction=1.0"])
    assert not build_model_args(full, hulls).with_segmentation


def test_train_args_and_loss_weights_come_from_the_train_section():
    train_keys = set(TrainSection.model_fields)
    assert {f.name for f in dataclasses.fields(LossWeights)} <= train_keys
    assert {f.name for f in dataclasses.fields(TrainArgs)} <= train_keys | {"weights"}
    cfg = load_config(PARAMS, ["train.w_seg=0.5", "train.lr_decay_epochs=[3]"])
    assert build_loss_weights(cfg.train) == LossWeights(w_2d=1.0, w_seg=0.5, w_reproj=1.0,
                                                        w_canon=1.0)
    # LossWeights' library defaults are params.yaml's values
    assert build_loss_weights(load_config(PARAMS).train) == LossWeights()
    first = build_train_args(cfg, "r0")
    assert (first.epochs, first.lr, first.lr_decay_epochs) == (
        cfg.train.epochs, cfg.train.lr, (3,))
    assert first.weights == build_loss_weights(cfg.train)
    assert first.steps_per_epoch == cfg.train.steps_per_epoch
    fresh = build_train_args(cfg, "r1")
    assert (fresh.epochs, fresh.lr) == (cfg.train.recursion_epochs, cfg.train.lr)
    tuned = build_train_args(
        load_config(PARAMS, ["train.fresh_start_each_recursion=false"]), "r1")
    assert tuned.lr == cfg.train.recursion_lr


def test_unsafe_yaml_is_refused(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("data: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_profile_runs_as_dvc_experiment():
    assert command_for("default") == ["dvc", "repro"]
    cmd = command_for("tiny")
    assert cmd[:3] == ["dvc", "exp", "run"]
    sets = {cmd[i + 1] for i in range(3, len(cmd), 2)}
    assert "train.epochs=2" in sets
    assert hydra_value([1, "a b", True, None]) == "[1,'a b',true,null]"
    # stage targets go last: dvc exp run -S ... prepare
    assert command_for("tiny", ("prepare",)) == [*cmd, "prepare"]
    assert command_for("default", ("prepare",)) == ["dvc", "repro", "prepare"]


def test_unknown_profile():
    with pytest.raises(ConfigError, match="no such profile"):
        command_for("nope")


def test_a_bad_profile_is_named_before_dvc_runs(tmp_path, monkeypatch):
    (tmp_path / "profiles").mkdir()
    (tmp_path / "params.yaml").write_text(PARAMS.read_text())
    (tmp_path / "profiles" / "odd.yaml").write_text("infer:\n  n_dropout: 1\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as exc:
        command_for("odd")
    assert str(exc.value).startswith("profiles/odd.yaml: infer.n_dropout: expected an integer >= 2")


# every bounded key, a value just outside its range and one just inside it
OUT_AND_IN = {
    "data.seed": (-1, 0),
    "data.image_size": (50, 48),
    "data.labeled_fraction": (0, 1),
    "data.pascal3d.bbox_enlarge": (0, 0.5),
    "data.synth.elevation_range": ("[-91,0]", "[-90,90]"),
    "data.synth.max_tilt": (-1, 0),
    "data.synth.fill_range": ("[0,1]", "[0.5,4]"),
    "data.synth.translation_jitter": (-0.1, 0),
    "data.synth.truncation_prob": (1.5, 1),
    "data.synth.truncation_range": ("[0.1,1]", "[0,0.9]"),
    "data.synth.shape_scale": (-1, 0),
    "data.synth.colour_jitter": (-1, 0),
    "data.synth.light_jitter": (-1, 0),
    "data.synth.noise_std_range": ("[-1,2]", "[0,0]"),
    "data.synth.blur_sigma_range": ("[-1,2]", "[0,0]"),
    "data.synth.visibility_tol": (-1, 0),
    "train.epochs": (0, 1),
    "train.recursion_epochs": (0, 1),
    "train.steps_per_epoch": (-1, 0),
    "train.batch_size": (0, 1),
    "train.unlabeled_fraction": (1.01, 1),
    "train.lr": (-1e-9, 0),
    "train.recursion_lr": (-1e-9, 0),
    "train.weight_decay": (-1e-9, 0),
    "train.lr_decay_epochs": ("[3,-1]", "[0,3]"),
    "train.w_2d": (-1, 0),
    "train.w_seg": (-1, 0),
    "train.w_reproj": (-1, 0),
    "train.w_canon": (-1, 0),
    "train.w_unlabeled": (-1, 0),
    "train.seed": (2**32, 2**32 - 1),
    "train.num_threads": (0, 1),
    "infer.n_dropout": (1, 2),
    "infer.alpha": (1, 0.999),
    "infer.alpha_decay": (0, 1),
    "infer.batch_size": (0, 1),
    "infer.seed": (-5, 0),
    "filter.occlusion_threshold": (-0.1, 0),
    "search.n_candidates": (0, 1),
    "search.sigma": (-0.01, 0),
    "search.n_rounds": (0, 1),
    "search.seed": (-2, 0),
    "search.online_every": (0, 1),
    "search.online_start_epoch": (-1, 0),
    "evaluate.batch_size": (0, 1),
    "report.gallery_samples": (-1, 0),
}


def test_every_bound_is_tested():
    from pph.config import BOUNDS

    assert set(OUT_AND_IN) == set(BOUNDS)


@pytest.mark.parametrize("key", sorted(OUT_AND_IN))
def test_a_value_out_of_range_stops_at_load_naming_file_key_and_range(key):
    bad, good = OUT_AND_IN[key]
    with pytest.raises(ConfigError) as exc:
        load_config(PARAMS, [f"{key}={bad}"])
    message = str(exc.value)
    assert message.startswith(f"--set {key}={bad}: {key}") and "expected" in message, message
    assert "\n" not in message
    load_config(PARAMS, [f"{key}={good}"])  # the limit itself, where it is admitted


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("data.image_size=50",
         "data.image_size: expected a multiple of 16 in [16, 4096] (the backbone's stride, 16), "
         "got 50"),
        ("infer.alpha=0", "infer.alpha: expected a level in (0, 1), got 0.0"),
        ("data.labeled_fraction=1.5",
         "data.labeled_fraction: expected a value in (0, 1], got 1.5"),
        ("train.batch_size=0", "train.batch_size: expected an integer >= 1, got 0"),
        ("train.lr=.nan", "train.lr: expected a number >= 0, got nan"),
        ("search.sigma=.inf", "search.sigma: expected a number >= 0, got inf"),
        ("train.lr_decay_epochs=[3,-1]",
         "train.lr_decay_epochs[1]: expected an integer >= 0, got -1"),
        ("data.seed=-1",  # numpy's SeedSequence traceback, from prepare, before
         "data.seed: expected an integer in [0, 4294967295] (numpy refuses negative seeds), "
         "got -1"),
        ("data.synth.fill_range=[0.9,0.5]",  # only when prepare built the generator, before
         "data.synth.fill_range: expected a pair [low, high] with low <= high, got [0.9, 0.5]"),
        ("data.synth.elevation_range=[-95,10]",
         "data.synth.elevation_range[0]: expected degrees in [-90, 90], got -95.0"),
        ("data.categories=[car,chair,car]",  # silently the same as [car, chair] before
         "data.categories: category 'car' is listed twice; expected each once"),
    ],
)
def test_range_errors_read_as_one_line(override, message):
    with pytest.raises(ConfigError) as exc:
        load_config(PARAMS, [override])
    assert str(exc.value) == f"--set {override}: {message}"


def test_a_bad_value_is_named_by_where_it_came_from(tmp_path):
    """The params file, the profile or the ``--set`` that gave the value (a message naming
    params.yaml for a value the file does not hold sent people to the wrong place)."""
    bad = tmp_path / "params.yaml"
    bad.write_text(PARAMS.read_text().replace("  batch_size: 32", "  batch_size: 0", 1))
    with pytest.raises(ConfigError) as exc:
        load_config(bad)
    assert str(exc.value) == f"{bad}: train.batch_size: expected an integer >= 1, got 0"
    load_config(bad, ["train.batch_size=8"])  # the override replaces the file's value
    good = tmp_path / "good" / "params.yaml"
    (good.parent / "profiles").mkdir(parents=True)
    good.write_text(PARAMS.read_text())
    overlay = good.parent / "profiles" / "odd.yaml"
    overlay.write_text("train:\n  batch_size: 0\ndata:\n  categories: [car, car]\n")
    with pytest.raises(ConfigError) as exc:
        load_config(good, profile="odd")
    assert str(exc.value).startswith(f"{overlay}: ")
    with pytest.raises(ConfigError) as exc:
        load_config(good, ["data.categories=[chair]"], profile="odd")
    assert str(exc.value) == f"{overlay}: train.batch_size: expected an integer >= 1, got 0"
    cases = {  # a section replaced by --set: its keys, and the items of a list, are the set's
        "train={}": "--set train={}: missing key train.",
        "data.categories=[car,7]": "--set data.categories=[car,7]: data.categories[1]: expected "
        "str, got 7",
    }
    for override, start in cases.items():
        with pytest.raises(ConfigError) as exc:
            load_config(PARAMS, [override])
        assert str(exc.value).startswith(start), str(exc.value)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model.d_model=97", "model.d_model = 97: expected even and divisible by n_heads = 4"),
        ("model.seg_dropout=1.0", "model.seg_dropout = 1.0: expected a probability in [0, 1)"),
        ("model.lifter_width=10", "model.lifter_width = 10: expected divisible by 4"),
    ],
)
def test_model_values_the_network_refuses_name_the_params_key(override, message):
    cfg = load_config(PARAMS, [override])  # ranges that depend on other keys: checked by ModelArgs
    with pytest.raises(ConfigError) as exc:
        build_model_args(cfg, build_hulls(cfg.data))
    assert str(exc.value) == message
