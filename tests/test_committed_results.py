"""Committed result files record where they came from without the machine's local paths."""

import json
import re
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
LOCAL = re.compile(r"^(/|[A-Za-z]:\\)|/(home|root|tmp|work|Users)/")


def _strings(obj, where=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _strings(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _strings(v, f"{where}[{i}]")
    elif isinstance(obj, str):
        yield where, obj


def test_no_result_file_records_an_absolute_local_path():
    files = sorted(RESULTS.glob("*.json"))
    assert files
    bad = [(f.name, where, s) for f in files for where, s in _strings(json.loads(f.read_text())) if LOCAL.search(s)]
    assert not bad, bad[:5]
