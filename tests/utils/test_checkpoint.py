"""Safe checkpoints: weights-only reads, one-line errors for bad files, no litter from killed saves."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_dexgrasp.runners import read_checkpoint
from torchrl_dexgrasp.utils.checkpoint import CheckpointError, atomic_save, safe_load
from torchrl_dexgrasp.utils.files import atomic_savez, atomic_write_json, remove_stale_temps, write_atomically


def test_round_trip_of_numpy_tensordicts_and_state_dicts(tmp_path):
    gen = np.random.default_rng(3)
    td = TensorDict({"obs": torch.ones(4, 2), "next": {"reward": torch.zeros(4, 1)}}, [4])
    obj = {"a": np.arange(5), "flags": np.zeros(3, bool), "gen": gen.bit_generator.state, "carrier": td,
           "t": (1, 2.5, "x", None), "opt": torch.optim.SGD([torch.nn.Parameter(torch.ones(2))], lr=0.1).state_dict()}
    atomic_save(obj, tmp_path / "c.pt")
    torch.load(tmp_path / "c.pt", weights_only=True)  # the file itself is weights-only
    back = safe_load(tmp_path / "c.pt")
    assert back["a"].dtype == np.int64 and back["a"].tolist() == [0, 1, 2, 3, 4]
    assert back["flags"].dtype == bool and back["gen"] == obj["gen"] and back["t"] == obj["t"]
    assert isinstance(back["carrier"], TensorDict) and back["carrier"].batch_size == torch.Size([4])
    assert torch.equal(back["carrier"]["next", "reward"], td["next", "reward"])


def test_an_object_that_is_not_plain_data_is_refused_where_it_sits(tmp_path):
    with pytest.raises(TypeError, match=r"checkpoint\.env\.sampler: a object cannot be stored"):
        atomic_save({"env": {"sampler": object()}}, tmp_path / "c.pt")
    assert not list(tmp_path.iterdir())  # nothing left behind


@pytest.mark.parametrize("content, message", [
    (b"", "is empty: not a checkpoint"),
    (os.urandom(4096), "is corrupt: not a torch file, or truncated"),
    (None, "is corrupt: not a torch file, or truncated"),  # a real checkpoint cut in half
])  # fmt: skip
def test_bad_files_name_themselves(tmp_path, content, message):
    path = tmp_path / "checkpoint.pt"
    if content is None:
        atomic_save({"w": torch.randn(1000)}, path)
        content = path.read_bytes()[:2000]
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as err:
        read_checkpoint(tmp_path)
    assert str(err.value) == f"{path} {message}" or str(err.value).startswith(f"{path} {message}")


class _Payload:
    def __reduce__(self):
        return (print, ("pickled code ran",))


def test_pickled_objects_are_not_run_unless_allowed(tmp_path, capsys):
    path = tmp_path / "checkpoint.pt"
    torch.save({"algorithm": {}, "policy": {}, "x": _Payload()}, path)
    with pytest.raises(CheckpointError, match="holds pickled Python objects, which can run code when loaded"):
        read_checkpoint(path)
    assert "pickled code ran" not in capsys.readouterr().out
    read_checkpoint(path, allow_pickle=True)  # a file of one's own, from before the safe format
    assert "pickled code ran" in capsys.readouterr().out


def test_a_file_that_is_no_runner_checkpoint(tmp_path):
    atomic_save({"weights": torch.ones(2)}, tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointError, match="is not a runner checkpoint"):
        read_checkpoint(tmp_path)


def test_stale_temps_of_dead_savers_are_removed_and_live_ones_kept(tmp_path):
    path = tmp_path / "checkpoint.pt"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        (tmp_path / f"checkpoint.pt.{dead.pid}.tmp").write_bytes(b"x" * 100)
        (tmp_path / f"checkpoint.pt.{live.pid}.tmp").write_bytes(b"x" * 100)
        (tmp_path / "other.pt.1.tmp").write_bytes(b"x")
        atomic_save({"w": torch.ones(1)}, path)
        left = sorted(p.name for p in tmp_path.iterdir())
        assert left == ["checkpoint.pt", f"checkpoint.pt.{live.pid}.tmp", "other.pt.1.tmp"]
    finally:
        live.kill()
        live.wait()
    assert [p.name for p in remove_stale_temps(path)] == [f"checkpoint.pt.{live.pid}.tmp"]


_SAVER = """
import sys, torch
from torchrl_dexgrasp.utils.checkpoint import atomic_save
i = 0
while True:
    atomic_save({"step": i, "w": torch.full((4_000_000,), float(i))}, sys.argv[1])
    i += 1
"""


def test_sigkill_mid_save_never_corrupts_and_leaves_no_litter_after_the_next_save(tmp_path):
    path = tmp_path / "checkpoint.pt"
    rng = np.random.default_rng(0)
    for _ in range(4):
        proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(path)])
        deadline = time.time() + 60
        while not path.exists() and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(float(rng.uniform(0.05, 0.5)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        ckpt = safe_load(path)  # the last complete save, never a torn one
        assert torch.equal(ckpt["w"], torch.full((4_000_000,), float(ckpt["step"])))
    atomic_save({"step": -1}, path)
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_a_json_record_is_replaced_whole_or_not_at_all(tmp_path):
    """``igsl.json``, ``metrics.json``, ``result.json``: what a resume or a later stage reads back."""
    path = tmp_path / "igsl.json"
    atomic_write_json({"iterations": [1]}, path)
    with pytest.raises(TypeError):
        atomic_write_json({"iterations": [1, torch.ones(1)]}, path)  # fails before the file is touched
    assert json.loads(path.read_text()) == {"iterations": [1]} and sorted(tmp_path.iterdir()) == [path]
    with pytest.raises(OSError):  # a write that dies midway (here: no room) leaves the last record and no litter
        write_atomically(path, lambda tmp: (Path(tmp).write_text("{\"iterations\": [1, "), _no_room()))
    assert json.loads(path.read_text()) == {"iterations": [1]} and sorted(tmp_path.iterdir()) == [path]


def test_an_npz_cache_is_written_under_its_own_name_and_a_dead_writers_temp_is_removed(tmp_path):
    """Task sets, task banks, convex decompositions: ``np.savez`` is given a file, so no ``.npz`` is
    appended to the temporary name and the stale-temp sweep finds what a killed writer left."""
    path = tmp_path / "tasks.npz"
    stale = tmp_path / "tasks.npz.999999999.tmp"  # a pid that no process has
    stale.write_bytes(b"half an npz")
    atomic_savez(path, a=np.arange(3), meta=np.array("{}"))
    with np.load(path) as npz:
        assert npz["a"].tolist() == [0, 1, 2] and str(npz["meta"]) == "{}"
    assert sorted(tmp_path.iterdir()) == [path]


def _no_room():
    raise OSError(28, "No space left on device")
