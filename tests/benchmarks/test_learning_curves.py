"""benchmarks/learning_curves.py: ``LABEL=PATH`` arguments whose label holds an ``=``."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import learning_curves  # noqa: E402


def test_a_label_may_hold_an_equals_sign_and_a_missing_label_says_so():
    assert learning_curves._label_and_path("seed 1, optim=fast (AMD)=results/a.json", "JSON") == (
        "seed 1, optim=fast (AMD)", "results/a.json")
    with pytest.raises(SystemExit, match="is not LABEL=RUN"):
        learning_curves._label_and_path("outputs/run", "RUN")
