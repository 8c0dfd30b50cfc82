"""Run metadata: every start of a run (the first and each resume) is recorded with the code it ran."""

import json

from torchrl_dexgrasp.utils.logging import record_start, run_metadata


def test_each_resume_adds_its_start_and_a_fresh_run_starts_the_list_anew(tmp_path):
    meta = run_metadata(seed=1, preset="cpu")
    first = record_start(tmp_path, meta, resume=False)
    assert len(first) == 1 and first[0]["commit"] == meta["commit"] and first[0]["cpu_model"] == meta["cpu_model"]
    assert first[0]["mujoco"] == meta["versions"]["mujoco"]
    other = {**meta, "commit": "0" * 40, "dirty": True}  # the run resumed by other code
    both = record_start(tmp_path, other, resume=True)
    assert [s["commit"] for s in both] == [meta["commit"], "0" * 40] and both[1]["dirty"] is True
    assert json.loads((tmp_path / "starts.json").read_text()) == both
    assert len(record_start(tmp_path, meta, resume=False)) == 1  # a new run in the same directory
