"""track-target scenario (quadlink.vision.tracking): feed-forward beats plain PID on the same seed."""

from __future__ import annotations

import json

from quadlink.vision.tracking import json_from_metrics, tracking_metrics


def test_feedforward_reduces_tracking_error_on_the_same_seed():
    m = tracking_metrics(seed=1, duration_s=12.0)
    ff, no = m["with_feedforward"], m["without_feedforward"]
    for r in (ff, no):
        assert not r["crashed"]
        assert r["detection_fraction"] > 0.9  # 5 % dropped frames
        assert r["tracking_rms_error_m"] < 0.6
        assert r["relative_estimate_rms_error_m"] < 0.1
    assert ff["tracking_rms_error_m"] < no["tracking_rms_error_m"]
    assert m["feedforward_gain_pct"] > 10.0
    out = json_from_metrics(m)
    assert set(out["tracking_rms_error_m"]) == {"feedforward", "no_feedforward"}
    assert out["feedforward_gain_pct"] == m["feedforward_gain_pct"]
    assert out["scenario"] == "track-target" and out["seed"] == 1 and out["crashed"] is False
    json.dumps(out)
