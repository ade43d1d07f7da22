"""The one-line checks on a policy's features and checkpoint files (idbf_lr/policies/checks.py)."""

from __future__ import annotations

import pytest
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import save_file

from idbf_lr.policies.checks import (
    check_checkpoint_exists,
    check_state_dict_file,
    looks_like_hub_repo_id,
    require_feature,
    require_image_feature,
)
from idbf_lr.policies.networks import mlp


@pytest.mark.parametrize(
    ("text", "is_repo_id"),
    [("me/idbf_nav", True), ("policies/nav/idbf", False), ("./me/x", False), ("/abs/x", False)],
)
def test_only_owner_slash_name_looks_like_a_hub_repo_id(text, is_repo_id):
    assert looks_like_hub_repo_id(text) is is_repo_id


def test_require_feature_names_the_missing_or_mistyped_feature():
    features = {"observation.state": PolicyFeature(FeatureType.STATE, (2,))}
    assert require_feature(features, "observation.state", FeatureType.STATE, "input", shape=(2,))
    with pytest.raises(ValueError, match="Missing input feature 'action'"):
        require_feature(features, "action", FeatureType.ACTION, "input")
    with pytest.raises(ValueError, match="must be of type ACTION, got STATE"):
        require_feature(features, "observation.state", FeatureType.ACTION, "input")
    with pytest.raises(ValueError, match=r"must have shape \(4,\), got \(2,\)"):
        require_feature(features, "observation.state", FeatureType.STATE, "input", shape=(4,))


def test_require_image_feature_wants_sizes_that_survive_the_halvings():
    features = {"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 64, 48))}
    assert require_image_feature(features, "observation.image", 4) == (3, 64, 48)
    with pytest.raises(ValueError, match="divisible by 32"):
        require_image_feature(features, "observation.image", 5)


def test_a_local_folder_without_config_is_one_line(tmp_path):
    with pytest.raises(FileNotFoundError, match="no idbf checkpoint at .* \\(config.json missing\\)"):
        check_checkpoint_exists(tmp_path / "nothing", "idbf")
    check_checkpoint_exists("me/idbf_nav", "idbf")  # a hub repo id is left to the hub


def test_weights_of_another_shape_are_named_with_both_shapes(tmp_path):
    model = mlp(3, (4,), 1)
    good, bad = tmp_path / "good.safetensors", tmp_path / "bad.safetensors"
    save_file(model.state_dict(), str(good))
    save_file(mlp(3, (5,), 1).state_dict(), str(bad))
    check_state_dict_file(model, good)
    with pytest.raises(
        ValueError, match=r"tensors differ in shape \(e.g. '0.bias': \(5,\) in file vs \(4,\)\)"
    ):
        check_state_dict_file(model, bad)
    (tmp_path / "junk.safetensors").write_bytes(b"not a file of tensors")
    with pytest.raises(ValueError, match="is not a readable safetensors file"):
        check_state_dict_file(model, tmp_path / "junk.safetensors")
