"""benchmarks/igsl_table.py reads a loop's record, an iteration ended before distilling included."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import igsl_table  # noqa: E402


def test_a_loop_that_stopped_on_its_specialists_has_no_generalist_row(tmp_path):
    split = {"train": {"success_held": 0.8, "success": 0.9}}
    gen = {"mean_held": 0.7, "splits": split}
    its = [{"iteration": 0, "specialists": {"mean_held": 0.75, "own_cluster_held": [0.7, 0.8]}, "generalist": gen,
            "specialist_frames": 8, "distill_frames": 4, "gain": None},
           {"iteration": 1, "specialists": {"mean_held": 0.74, "own_cluster_held": [0.7, 0.78]}, "generalist": None,
            "specialist_frames": 8, "distill_frames": 0, "gain": -0.01}]  # fmt: skip
    (tmp_path / "igsl.json").write_text(json.dumps({"clusters": 2, "config": {}, "iterations": its,
                                                    "initial": {"mean_held": 0.6, "splits": split}}))  # fmt: skip
    rows = igsl_table.loop(tmp_path)["rows"]
    assert [r["frames"] for r in rows] == [0, 12, 20]  # no start result.json: frames from the loop's start
    assert rows[1]["generalist"] == 0.7 and rows[1]["splits"]["train"]["held"] == 0.8
    assert rows[2]["generalist"] is None and rows[2]["splits"] == {} and rows[2]["specialists"] == 0.74
    # stopped while distilling iteration 1's specialists: they were evaluated ("pending"), no generalist yet
    pending = {**its[1], "iteration": 1, "generalist": None}
    (tmp_path / "igsl.json").write_text(json.dumps({"clusters": 2, "config": {}, "iterations": its[:1],
                                                    "pending": pending,
                                                    "initial": {"mean_held": 0.6, "splits": split}}))  # fmt: skip
    rows = igsl_table.loop(tmp_path)["rows"]
    assert [r["frames"] for r in rows] == [0, 12, 20] and rows[2]["pending"] and rows[2]["generalist"] is None
    assert rows[2]["own_cluster"] == [0.7, 0.78] and "pending" not in rows[1]


def test_a_loop_from_a_policy_file_counts_that_policys_frames(tmp_path):
    from torchrl_dexgrasp.modules.specs import mlp_policy_spec, save_policy

    spec = mlp_policy_spec(obs_dim=4, action_dim=2, hidden=(8,))
    save_policy(tmp_path / "sg1.pt", spec, spec.build(), {"frames": 100})
    its = [{"iteration": 0, "specialists": {"mean_held": 0.75, "own_cluster_held": [0.75]}, "generalist": None,
            "specialist_frames": 8, "distill_frames": 0, "gain": None}]  # fmt: skip
    run = tmp_path / "loop"
    run.mkdir()
    (run / "igsl.json").write_text(json.dumps({"clusters": 1, "config": {}, "iterations": its,
                                               "initial": {"mean_held": 0.6, "splits": {}}}))  # fmt: skip
    (run / "result.json").write_text(json.dumps({"start": str(tmp_path / "sg1.pt")}))  # an older result: no start_meta
    assert [r["frames"] for r in igsl_table.loop(run)["rows"]] == [100, 108]
    (run / "result.json").write_text(json.dumps({"start": "gone.pt", "start_meta": {"frames": 50}}))
    assert [r["frames"] for r in igsl_table.loop(run)["rows"]] == [50, 58]


def test_an_arm_comes_from_a_committed_table(tmp_path):
    table = tmp_path / "table.json"
    table.write_text(json.dumps({"loops": {"kl4": {"run": "outputs/igsl_kl4", "rows": [{"iteration": -1}]}}}))
    assert igsl_table.loop_or_committed(f"{table}#kl4")["run"] == "outputs/igsl_kl4"
    import pytest

    with pytest.raises(SystemExit, match="has no loop 'k2'"):
        igsl_table.loop_or_committed(f"{table}#k2")


def test_a_dapg_arm_without_its_bc_term_does_not_count_the_specialists_frames(tmp_path):
    its = [{"iteration": 0, "specialists": {"mean_held": 0.75, "own_cluster_held": [0.75]},
            "generalist": {"mean_held": 0.7, "splits": {}}, "specialist_frames": 8, "distill_frames": 4, "gain": 0.1}]
    (tmp_path / "igsl.json").write_text(json.dumps({"clusters": 1, "config": {"distiller": "dapg"}, "iterations": its,
                                                    "initial": {"mean_held": 0.6, "splits": {}}}))  # fmt: skip
    for bc_coeff, frames in [(0.1, 12), (0, 4)]:  # bc_coeff=0: PPO from the start, the teachers unused
        config = {"igsl": {"distiller": "dapg"}, "dapg": {"bc_coeff": bc_coeff}}
        (tmp_path / "result.json").write_text(json.dumps({"start_meta": {"frames": 0}, "config": config}))
        table = igsl_table.loop(tmp_path)
        assert [r["frames"] for r in table["rows"]] == [0, frames] and table["teachers_teach"] == (bc_coeff > 0)


def test_one_iteration_arms_become_bars_with_the_start_where_they_share_it(tmp_path):
    def arm(name, start_clusters, held):
        split = lambda v: {s: {"success_held": v, "success": v} for s in igsl_table.SPLITS}  # noqa: E731
        its = [{"iteration": 0, "specialists": {"mean_held": 0.9, "own_cluster_held": [0.9]},
                "generalist": {"mean_held": held, "splits": split(held)}, "specialist_frames": 8, "distill_frames": 4,
                "gain": None}]  # fmt: skip
        (tmp_path / name).mkdir()
        (tmp_path / name / "igsl.json").write_text(json.dumps({
            "clusters": 2, "config": {}, "iterations": its, "initial": {"mean_held": start_clusters,
                                                                        "splits": split(0.8)}}))  # fmt: skip
        return igsl_table.loop(tmp_path / name)

    values = igsl_table.bar_values({"k2": arm("k2", 0.85, 0.9), "k4": arm("k4", 0.83, 0.004)})
    assert list(values) == ["start", "k2", "k4"]
    assert values["start"] == [None, 0.8, 0.8, 0.8]  # their own clusters differ: no common start there
    assert values["k2"] == [0.9] * 4 and values["k4"] == [0.004] * 4  # a collapsed arm keeps its value
    igsl_table.bars({"k2": arm("k2b", 0.85, 0.9)}, tmp_path / "bars.png")
    assert (tmp_path / "bars.png").stat().st_size > 0


def test_a_vision_loop_counts_its_start_students_frames(tmp_path):
    its = [{"iteration": 0, "specialists": {"mean_held": 0.75, "own_cluster_held": [0.75]}, "generalist": None,
            "specialist_frames": 8, "distill_frames": 0, "gain": None}]  # fmt: skip
    (tmp_path / "loop").mkdir()
    (tmp_path / "loop" / "igsl.json").write_text(json.dumps({"clusters": 1, "config": {}, "iterations": its,
                                                             "initial": {"mean_held": 0.6, "splits": {}}}))  # fmt: skip
    # VG_1 a saved student (start=): its frames as the run's start_meta records them
    (tmp_path / "result.json").write_text(json.dumps({"start": "vg1.pt", "start_meta": {"frames": 30}, "loop": {}}))
    assert [r["frames"] for r in igsl_table.loop(tmp_path)["rows"]] == [30, 38]
    # VG_1 distilled by the run itself: that distillation's frames
    (tmp_path / "result.json").write_text(json.dumps({"final": {"frames": 40}, "loop": {}}))
    assert [r["frames"] for r in igsl_table.loop(tmp_path)["rows"]] == [40, 48]
