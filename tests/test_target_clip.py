"""The CLIP target resolver (issue 31) on a tiny random-weight CLIP that the test builds and saves in the Hugging
Face layout: the loader, its one-line errors, and which instance the resolver picks."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("transformers")

from agents.perception.clip import ClipWeightsError, instance_crops, load_clip  # noqa: E402
from agents.perception.target import ClipResolver, SegmentedViews, make_resolver  # noqa: E402

RED, BLUE = 3, 7


@pytest.fixture(scope="module")
def clip_folder(tmp_path_factory):
    """A 1-layer CLIP (16-wide, 32 px images) and a byte-level tokenizer without merges (every character a token)."""
    import torch
    from tokenizers.pre_tokenizers import ByteLevel
    from transformers import CLIPConfig, CLIPModel

    folder = tmp_path_factory.mktemp("tiny_clip")
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in sorted(ByteLevel.alphabet()):
        vocab[c], vocab[c + "</w>"] = len(vocab), len(vocab) + 1
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n")
    small = dict(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2)
    ids = dict(bos_token_id=0, eos_token_id=1, pad_token_id=1)
    text = dict(small, vocab_size=len(vocab), max_position_embeddings=64, **ids)
    torch.manual_seed(0)
    config = CLIPConfig(text_config=text, vision_config=dict(small, image_size=32, patch_size=8), projection_dim=8)
    CLIPModel(config).save_pretrained(folder)
    return folder


def two_objects() -> SegmentedViews:
    """Two views of a red square (id 3, larger in view 0) and a blue one (id 7, left of it) on grey."""
    rgb = np.full((2, 40, 40, 3), 90, np.uint8)
    masks = np.zeros((2, 40, 40), np.int32)
    for v, (r0, c0, n) in enumerate(((6, 22, 12), (8, 24, 6))):
        masks[v, r0 : r0 + n, c0 : c0 + n] = RED
        rgb[v, r0 : r0 + n, c0 : c0 + n] = (220, 30, 30)
    masks[:, 10:18, 4:12] = BLUE
    rgb[:, 10:18, 4:12] = (30, 30, 220)
    return SegmentedViews(rgb, masks, np.tile(np.eye(3), (2, 1, 1)), np.tile(np.eye(4), (2, 1, 1)))


def test_the_loader_loads_the_tiny_model(clip_folder) -> None:
    model, tokenizer, (mean, std) = load_clip(clip_folder)
    assert type(model).__name__ == "CLIPModel" and model.config.vision_config.image_size == 32
    assert tokenizer("a photo of the red cup")["input_ids"][0] == 0 and len(mean) == len(std) == 3
    resolver = ClipResolver(str(clip_folder))
    e = resolver.scorer.embed_text("a photo of the red cup")
    assert e.shape == (8,) and np.isclose(np.linalg.norm(e), 1.0)


def test_a_missing_or_incomplete_folder_is_one_line(tmp_path, clip_folder) -> None:
    missing = tmp_path / "no_such_clip"
    with pytest.raises(ClipWeightsError, match=f"CLIP weights folder {missing} does not exist") as err:
        load_clip(missing)
    assert "\n" not in str(err.value)
    (tmp_path / "config.json").write_text((clip_folder / "config.json").read_text())
    with pytest.raises(ClipWeightsError, match=f"{tmp_path} lacks config.json or model.safetensors"):
        ClipResolver(str(tmp_path))
    (tmp_path / "model.safetensors").write_bytes((clip_folder / "model.safetensors").read_bytes())
    with pytest.raises(ClipWeightsError, match="lacks the tokenizer"):
        make_resolver("clip", str(tmp_path))
    with pytest.raises(ValueError, match="target_by='clip' needs clip_weights"):
        make_resolver("clip")


def test_crops_are_square_with_the_background_greyed() -> None:
    views = two_objects()
    crops = instance_crops(views.rgb, views.masks, views.ids)
    red = crops[RED]  # from view 0, where it shows most: 12 px and a 2 px margin each side
    assert red.shape == (16, 16, 3) and tuple(red[8, 8]) == (220, 30, 30)
    assert tuple(red[0, 0]) == (123, 117, 104)  # CLIP's mean colour, not the scene's grey
    assert crops[BLUE].shape == (12, 12, 3)


def test_the_resolver_returns_an_instance_deterministically(clip_folder) -> None:
    views = two_objects()
    resolver = make_resolver("clip", str(clip_folder))
    picks = {resolver.resolve({"text": "the red cup"}, views) for _ in range(2)}
    assert len(picks) == 1 and picks <= {RED, BLUE}
    scores = resolver.scores({"text": "the red cup"}, views)
    assert set(scores) == {RED, BLUE} and np.isclose(sum(scores.values()), 1.0)


def test_the_resolver_picks_the_instance_whose_crop_matches(clip_folder, monkeypatch) -> None:
    """Embeddings planted so that a red crop lies along "red" and a blue one along "blue": the matching one wins,
    and a place word ranks equal look-alikes by position (no workspace: left in the image is left)."""
    resolver = ClipResolver(str(clip_folder))

    def images(crops):
        return np.array([[1.0, 0.0] if c[..., 0].mean() > c[..., 2].mean() else [0.0, 1.0] for c in crops])

    monkeypatch.setattr(resolver.scorer, "embed_images", images)
    monkeypatch.setattr(resolver.scorer, "embed_text", lambda t: np.array([1.0, 0.0] if "red" in t else [0.0, 1.0]))
    views = two_objects()
    assert resolver.resolve({"text": "the red cup"}, views) == RED
    assert resolver.resolve({"text": "the blue cup"}, views) == BLUE
    assert resolver.phrase("the blue wine glass on the left") == "a photo of the blue wine glass"
    monkeypatch.setattr(resolver.scorer, "embed_images", lambda crops: np.ones((len(crops), 2)) / np.sqrt(2))
    assert resolver.resolve({"text": "the red cup on the left"}, views) == BLUE
    assert resolver.resolve({"text": "the red cup on the right"}, views) == RED


def test_retrieval_config_refuses_clip_without_weights(clip_folder) -> None:
    from agents.planners.retrieval import RetrievalConfig

    with pytest.raises(ValueError, match="target_by='clip' needs clip_weights"):
        RetrievalConfig(target_by="clip")
    with pytest.raises(ValueError, match="clip_weights is for target_by='clip'"):
        RetrievalConfig(target_by="text", clip_weights=str(clip_folder))
    assert RetrievalConfig(target_by="clip", clip_weights=str(clip_folder)).clip_weights == str(clip_folder)


def test_eval_resolves_the_target_with_clip_in_its_episodes(tmp_path, clip_folder, monkeypatch) -> None:
    """`dreamgrasp eval --target-by clip --clip-weights DIR`: the episode's agent resolves the env's prompt with the
    tiny CLIP (on the observation's masks), the folder is recorded absolute; planning is cut short after it."""
    from agents.agent import NoPlan, NoPlanStage
    from agents.cli import main
    from agents.planners.retrieval import RetrievalAgent

    resolved, resolve = [], RetrievalAgent._resolve_target

    def resolve_then_stop(self, obs, info, scene):
        resolve(self, obs, info, scene)
        resolved.append((self.config.clip_weights, self.target, set(scene.instances)))
        raise NoPlan(NoPlanStage.TARGET_LOST, " (stopped by the test)")

    monkeypatch.setattr(RetrievalAgent, "_resolve_target", resolve_then_stop)
    monkeypatch.chdir(clip_folder.parent)
    out = tmp_path / "run"
    argv = ["eval", "--env", "DreamGrasp/TargetRetrieval-v1", "--objects", "3", "--episodes", "1", "-q"]
    argv += ["--image-size", "32", "--target-by", "clip", "--clip-weights", clip_folder.name, "--out", str(out)]
    assert main(argv) == 0
    [(weights, target, ids)] = resolved
    assert weights == str(clip_folder.resolve()) and target in ids
    assert json.loads((out / "config.json").read_text())["clip_weights"] == str(clip_folder.resolve())
