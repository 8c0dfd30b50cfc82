"""benchmarks/vision_table.py: per-task rates of an evaluation and the paired difference."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import vision_table  # noqa: E402


def _evaluation(path: Path, held: dict[str, list[int]]) -> Path:
    """A recipes/evaluate.py result: per split, one held count (of 10 episodes) per task."""
    per_task = [{"name": f"{split}_{i}", "split": split, "episodes": 10, "success": h, "success_held": h}
                for split, counts in held.items() for i, h in enumerate(counts)]  # fmt: skip
    summary = {}
    for split, counts in held.items():
        rate = sum(counts) / (10 * len(counts))
        summary[split] = {"tasks": len(counts), "episodes": 10 * len(counts), "success": rate, "success_held": rate}
    path.mkdir()
    (path / "result.json").write_text(json.dumps({"recipe": "evaluate", "summary": summary, "per_task": per_task,
                                                  "config": {"episodes_per_task": 10}}))  # fmt: skip
    return path


def test_paired_difference_is_the_mean_task_gap_with_a_t_interval():
    ref = {"a": 0.5, "b": 0.7, "c": 0.9}
    other = {"a": 0.6, "b": 0.9, "c": 0.9, "only_here": 0.0}  # a task the reference lacks is left out
    d = vision_table.paired_difference(other, ref)
    assert d["tasks"] == 3
    assert d["mean"] == pytest.approx(0.1)
    sd = math.sqrt(((0.1 - 0.1) ** 2 + (0.2 - 0.1) ** 2 + (0.0 - 0.1) ** 2) / 2)
    assert d["ci95"] == pytest.approx(4.302653 * sd / math.sqrt(3), rel=1e-5)  # t(0.975, 2 dof)
    assert vision_table.paired_difference({"a": 1.0}, ref) is None  # one shared task: no interval


def test_per_task_rates_of_an_evaluation_and_none_for_another_recipe(tmp_path):
    run = _evaluation(tmp_path / "ev", {"train": [10, 5], "unseen_object": [0]})
    assert vision_table.per_task_held(run) == {"train": {"train_0": 1.0, "train_1": 0.5},
                                               "unseen_object": {"unseen_object_0": 0.0}}  # fmt: skip
    other = tmp_path / "ppo"
    other.mkdir()
    (other / "result.json").write_text(json.dumps({"recipe": "ppo", "eval": {}}))
    assert vision_table.per_task_held(other) is None


def test_the_table_pairs_evaluations_and_goal_zero_sets_no_goal(tmp_path, monkeypatch):
    splits = ("train", "unseen_object", "unseen_category")
    a = _evaluation(tmp_path / "a", {s: [5, 6, 7] for s in splits})
    b = _evaluation(tmp_path / "b", {s: [6, 7, 8] for s in splits})
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "vision_table.py"), f"A={a}", f"B={b}",
                          "--reference", "A", "--goal", "0", "--name", str(tmp_path / "t")],
                         capture_output=True, text=True, check=True)  # fmt: skip
    record = json.loads((tmp_path / "t.json").read_text())
    assert record["goal"] is None and "goal_met" not in record["policies"]["B"]
    paired = record["policies"]["B"]["paired_difference"]
    assert all(paired[s]["mean"] == pytest.approx(0.1) and paired[s]["ci95"] == pytest.approx(0.0) for s in splits)
    assert "goal" not in out.stdout.split("\n", 1)[1]
