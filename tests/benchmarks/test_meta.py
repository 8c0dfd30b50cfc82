"""benchmarks/_meta.py: the ``LABEL=PATH`` arguments every table and plot script reads."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import eval_curves  # noqa: E402
from _meta import label_and_path  # noqa: E402


def test_a_label_may_hold_an_equals_sign_and_a_missing_label_says_so():
    assert label_and_path("seed 1, optim=fast (AMD)=results/a.json", "learning_curves", "JSON") == (
        "seed 1, optim=fast (AMD)", "results/a.json")
    for bad in ("outputs/run", "=outputs/run", "label="):
        with pytest.raises(SystemExit, match=r"^learning_curves: .* is not LABEL=RUN$"):
            label_and_path(bad, "learning_curves")


def test_a_script_refuses_an_argument_without_a_label_in_one_line(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["eval_curves.py", "outputs/run", "--name", "x"])
    with pytest.raises(SystemExit, match=r"^eval_curves: 'outputs/run' is not LABEL=RUN$"):
        eval_curves.main()
