"""Choosing how the retrieval agent resolves the env's prompt from the command line (issue 31): `--target-by` and
`--clip-weights` on eval and rollout, checked in one line before anything runs, carried by the EpisodeSpec to the
workers, recorded in the run folder's identity, and reaching the RetrievalAgent's config."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from types import SimpleNamespace

import pytest

from agents.agent import NoPlan, NoPlanStage
from agents.cli import main
from agents.evaluation.episode import EpisodeSpec

RETRIEVAL, DECLUTTER = "DreamGrasp/TargetRetrieval-v1", "DreamGrasp/ShelfDeclutter-v1"
FACTORY = str(Path(__file__).resolve().parents[1] / "examples" / "custom_agent.py") + ":make_agent"
TINY_EVAL = ["eval", "--env", RETRIEVAL, "--objects", "3", "--episodes", "1", "--image-size", "32", "-q"]


@pytest.fixture
def configs(monkeypatch) -> list:
    """The RetrievalConfig of every agent reset in this process; the reset then stops the episode (no planning)."""
    from agents.planners.retrieval import RetrievalAgent

    seen: list = []

    def reset(self, obs, info):
        seen.append(self.config)
        raise NoPlan(NoPlanStage.TARGET_LOST, " (stopped by the test)")

    monkeypatch.setattr(RetrievalAgent, "reset", reset)
    return seen


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["eval", "--env", DECLUTTER, "--target-by", "text"], "--target-by: only for a retrieval env"),
        (
            ["eval", "--env", RETRIEVAL, "--objects", "3", "--obs-mode", "rgb", "--target-by", "id"],
            "id needs --obs-mode rgb+masks",
        ),
        (["eval", "--env", RETRIEVAL, "--objects", "3", "--target-by", "clip"], "clip needs --clip-weights DIR"),
        (
            ["eval", "--env", RETRIEVAL, "--objects", "3", "--target-by", "clip", "--clip-weights", "no_clip"],
            "does not exist",
        ),
        (
            ["eval", "--env", RETRIEVAL, "--objects", "3", "--clip-weights", "."],
            "--clip-weights: only with --target-by clip",
        ),
        (["eval", "--env", RETRIEVAL, "--objects", "3", "--agent", FACTORY, "--target-by", "point"], "is a factory"),
        (["eval", "--protocol", "declutter-2-dev", "--target-by", "point"], "only for a retrieval env"),
        (["eval", "--env", RETRIEVAL, "--objects", "3", "--target-by", "label"], "invalid choice: 'label'"),
        (["rollout", "--env", DECLUTTER, "--target-by", "text"], "--target-by: only for a retrieval env"),
        (["rollout", "--env", RETRIEVAL, "--target", "the red cup", "--target-by", "point"], "needs --target-point"),
        (["rollout", "--env", RETRIEVAL, "--target-point", "0,9,9", "--target-by", "text"], "text needs --target"),
        (["rollout", "--env", RETRIEVAL, "--target", "the red cup", "--target-by", "id"], "give no simulator id"),
    ],
)
def test_a_target_choice_that_does_not_fit_is_one_line(tmp_path, capsys, argv, words) -> None:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and words in err[-1] and not any("Traceback" in line for line in err)
    assert not (tmp_path / "out").exists()


def test_eval_target_by_reaches_the_agent_and_the_run_folders_identity(tmp_path, configs) -> None:
    out = tmp_path / "run"
    assert main([*TINY_EVAL, "--target-by", "text", "--out", str(out)]) == 0
    assert [c.target_by for c in configs] == ["text"]
    config = json.loads((out / "config.json").read_text())
    assert config["target_by"] == "text" and config["clip_weights"] is None
    episode = json.loads((out / "episodes" / "3obj_seed0" / "episode.json").read_text())
    assert episode["spec"]["target_by"] == "text" and episode["planner_config"]["target_by"] == "text"
    for changed in (["--target-by", "point"], []):  # another choice, or the default (by obs mode), is another run
        with pytest.raises(SystemExit, match="target_by 'text' here"):
            main([*TINY_EVAL, *changed, "--out", str(out)])
    assert len(configs) == 1


def test_rollout_target_by_reaches_the_agent(tmp_path, configs) -> None:
    argv = ["rollout", "--env", RETRIEVAL, "--objects", "3", "--target", "the red cup", "--target-by", "text"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 0
    assert [c.target_by for c in configs] == ["text"]


def test_the_choice_travels_in_the_spec_and_only_to_built_in_retrieval_agents() -> None:
    from agents.registry import make_agent

    spec = EpisodeSpec(RETRIEVAL, "oracle", 3, 0, target_by="clip", clip_weights="/models/clip")
    assert pickle.loads(pickle.dumps(spec)) == spec  # what the process and Ray backends send
    declutter = SimpleNamespace(unwrapped=SimpleNamespace(task_name="declutter"))
    with pytest.raises(ValueError, match="are for a retrieval env"):
        make_agent("oracle", declutter, 0, target_by="text")
    with pytest.raises(ValueError, match="is a factory: it resolves the target itself"):
        make_agent(FACTORY, declutter, 0, target_by="text")
    retrieval = SimpleNamespace(unwrapped=SimpleNamespace(task_name="retrieval"))
    assert make_agent("oracle", retrieval, 0, target_by="point").config.target_by == "point"


def test_a_folder_written_before_the_choice_existed_resumes_only_by_obs_mode(tmp_path) -> None:
    from agents.evaluation.evaluate import EvalSettings, run_eval

    old = {"env": RETRIEVAL, "agent": "oracle", "object_split": "test", "image_size": 32, "protocol": None}
    (tmp_path / "config.json").write_text(json.dumps(old))
    settings = EvalSettings(RETRIEVAL, "oracle", tmp_path, objects=[3], episodes=1, image_size=32, progress=False)
    settings.target_by = "point"
    with pytest.raises(ValueError, match="target_by") as refused:
        run_eval(settings)
    assert "point" in str(refused.value) and "\n" not in str(refused.value)
