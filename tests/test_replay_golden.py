"""The replay golden file: a committed record of the EKF's numbers on a fixed flight.

Regenerate after an intended numerical change with ``make golden`` and commit the
diff (tools/make_replay_golden.py says how the record is made).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "golden" / "replay_fig18.json"


def _tool() -> Any:
    spec = importlib.util.spec_from_file_location(
        "make_replay_golden", REPO / "tools" / "make_replay_golden.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_replay_matches_the_golden_file() -> None:
    want = json.loads(GOLDEN.read_text(encoding="utf-8"))
    got = _tool().golden_record()
    hint = "numbers changed: if intended, `make golden` and commit tests/golden/replay_fig18.json"
    assert got["flight"] == want["flight"] and got["row_step"] == want["row_step"]
    assert got["imu_samples"] == want["imu_samples"], hint
    assert got["init_t_s"] == want["init_t_s"], hint
    np.testing.assert_array_equal(got["t_s"], want["t_s"], err_msg=hint)
    np.testing.assert_allclose(got["x"], want["x"], rtol=1e-9, atol=1e-12, err_msg=hint)
    np.testing.assert_allclose(got["p_diag"], want["p_diag"], rtol=1e-9, atol=1e-15, err_msg=hint)
    for name, inn in want["innovations"].items():
        assert got["innovations"][name]["status_counts"] == inn["status_counts"], (name, hint)
        assert np.isclose(got["innovations"][name]["nis_sum"], inn["nis_sum"], rtol=1e-7), name
