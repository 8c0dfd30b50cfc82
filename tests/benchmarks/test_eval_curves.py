"""benchmarks/eval_curves.py: a run's periodic evaluations and the idle clock of its knobs."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import eval_curves  # noqa: E402


def test_a_finished_run_is_read_from_its_result_and_the_idle_rate_matches_its_knobs(tmp_path):
    evals = [{"frames": 250048, "time/train_s": 900.0, "eval/train/success_held": 0.8, "eval/train/success": 0.9}]
    config = {"distill": {"replay_ratio": 0.5}, "collector": {"rollout_steps": 8}}
    (tmp_path / "result.json").write_text(json.dumps({"evals": evals, "config": config}))
    got, cfg, finished = eval_curves.read_run(tmp_path)
    assert got == evals and cfg == config and finished
    throughput = {"median": {"train_r0.5_t8_fps": 400.0, "train_r1_fps": 250.0, "train_r2_fps": 190.0}}
    assert eval_curves.idle_fps(throughput, 0.5, 8) == 400.0
    assert eval_curves.idle_fps(throughput, 1.0, 1) == 250.0 and eval_curves.idle_fps(throughput, 2.0, 1) == 190.0
    assert eval_curves.idle_fps(throughput, 2.0, 8) is None  # not measured: no idle clock for that run


def test_a_directory_without_a_run_is_refused_in_one_line(tmp_path):
    with pytest.raises(SystemExit, match="has neither result.json nor checkpoint.pt"):
        eval_curves.read_run(tmp_path)


def test_the_first_evaluation_at_the_bar_needs_every_split_it_has():
    rows = [{"frames": 1, "train": {"held": 0.9}, "unseen_object": {"held": 0.7}},
            {"frames": 2, "train": {"held": 0.7}, "unseen_object": {"held": 0.85}},
            {"frames": 3, "train": {"held": 0.8}, "unseen_object": {"held": 0.8}}]  # fmt: skip
    assert eval_curves.first_at(rows, 0.8) == 3
    assert eval_curves.first_at(rows, 0.95) is None
    assert eval_curves.first_at([{"frames": 5, "train": {"held": 0.81}}], 0.8) == 5  # a box run: one split
