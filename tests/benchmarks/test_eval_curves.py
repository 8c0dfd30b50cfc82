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


def test_committed_results_are_read_as_runs_whose_directories_are_gone(tmp_path):
    evals = [{"frames": 1000, "eval/train/success_held": 0.5, "eval/train/success": 0.7}]
    config = {"seed": 3, "distill": {"replay_ratio": 2.0}}
    kept = tmp_path / "curves.json"  # what learning_curves.py commits: the run's result.json under "result"
    kept.write_text(json.dumps({"run": "outputs/box", "result": {"evals": evals, "config": config}}))
    got, rows, cfg, finished, recorded = eval_curves.read_source(str(kept))
    assert got == evals and rows is None and cfg == config and finished and recorded == {"run": "outputs/box"}
    row = {"frames": 1000, "train_s": 5.0, "train": {"held": 0.5, "reached": 0.7}}
    earlier = tmp_path / "earlier.json"  # an eval_curves result: one of its runs, by label
    earlier.write_text(json.dumps({"runs": {"r1": {"run": "outputs/v", "seed": 0, "evals": [row]}}}))
    got, rows, _, _, recorded = eval_curves.read_source(f"{earlier}#r1")
    assert got is None and rows == [row] and recorded["run"] == "outputs/v"
    with pytest.raises(SystemExit, match=r"pick one of its runs with '#<label>', one of \['r1'\]"):
        eval_curves.read_source(str(earlier))
    with pytest.raises(SystemExit, match="holds one run"):
        eval_curves.read_source(f"{kept}#r1")
    with pytest.raises(SystemExit, match="no result file"):
        eval_curves.read_source(str(tmp_path / "gone.json"))


def test_the_script_compares_a_committed_run_with_a_live_one(tmp_path, monkeypatch):
    live = tmp_path / "live"
    live.mkdir()
    evals = [{"frames": f, "time/train_s": f / 100, "eval/train/success_held": h, "eval/train/success": 1.0}
             for f, h in ((1000, 0.2), (2000, 0.9), (5000, 0.95))]  # fmt: skip
    (live / "result.json").write_text(json.dumps({"evals": evals, "config": {"seed": 1, "preset_name": "cpu"}}))
    kept = tmp_path / "kept.json"
    kept.write_text(json.dumps({"result": {"evals": evals[:1], "config": {"seed": 0, "preset_name": "cpu"}}}))
    written = {}
    monkeypatch.setattr(eval_curves, "write_result", lambda name, out: written.update(out))
    monkeypatch.setattr(eval_curves, "ROOT", tmp_path)
    monkeypatch.setattr(sys, "argv", ["eval_curves", f"s0={kept}", f"s1={live}", "--bar", "0.8",
                                      "--max-frames", "2000", "--name", "t"])  # fmt: skip
    eval_curves.main()
    runs = written["runs"]
    assert [r["frames"] for r in runs["s1"]["evals"]] == [1000, 2000]  # the frame limit applies
    assert runs["s1"]["first_at_bar"] == 2000 and runs["s0"]["first_at_bar"] is None
    assert runs["s0"]["seed"] == 0 and runs["s1"]["seed"] == 1 and written["preset"] == "cpu"
    assert (tmp_path / "docs" / "figures" / "t.png").is_file()
