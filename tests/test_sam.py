"""The SAM loader on a tiny random-weight SAM that the test builds and saves (the Hugging Face layout)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import dreamgrasp_env  # noqa: F401

transformers = pytest.importorskip("transformers")

from agents.perception.sam import SamConfig, SamSegmenter, SamWeightsError, load_sam  # noqa: E402


@pytest.fixture(scope="module")
def sam_folder(tmp_path_factory):
    import torch
    from transformers import SamConfig as HFSamConfig
    from transformers import SamModel

    torch.manual_seed(0)
    config = HFSamConfig(
        vision_config=dict(
            hidden_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            mlp_dim=64,
            output_channels=32,
            image_size=128,
            global_attn_indexes=[0],
            window_size=4,
            num_pos_feats=16,
        ),
        prompt_encoder_config=dict(hidden_size=32, image_size=128, mask_input_channels=4, image_embedding_size=8),
        mask_decoder_config=dict(
            hidden_size=32, num_hidden_layers=1, num_attention_heads=2, mlp_dim=64, iou_head_hidden_dim=32
        ),
    )
    folder = tmp_path_factory.mktemp("tiny_sam")
    SamModel(config).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def scene():
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", image_size=96, num_objects=3, obs_mode="rgb")
    obs, info = env.reset(seed=1)
    env.close()
    return obs, info


def test_sam_on_tiny_weights_returns_masks_of_the_images_size(sam_folder, scene):
    obs, info = scene
    seg = SamSegmenter(sam_folder, SamConfig(pred_iou_threshold=-1e9, stability_threshold=0.0, point_stride=12))
    fg = seg.background.foreground(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
    points = seg.prompts(fg[0])
    assert len(points) > 0 and fg[0][points[:, 1].astype(int), points[:, 0].astype(int)].all()
    masks, scores = seg.masks(obs["rgb"][0], points)
    assert masks.shape == (len(points), 96, 96) and masks.dtype == bool and scores.shape == (len(points),)
    labels = seg.segment(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"], info["shelf"])
    assert labels.shape == (2, 96, 96)
    assert np.array_equal(labels > 0, fg)  # every foreground pixel has an instance, the shelf none


def test_missing_or_incomplete_weights_folder_is_named(tmp_path):
    missing = tmp_path / "no_such_sam"
    with pytest.raises(SamWeightsError, match=f"SAM weights folder {missing} does not exist"):
        load_sam(missing)
    with pytest.raises(SamWeightsError, match=f"{tmp_path} lacks config.json"):
        SamSegmenter(tmp_path)
