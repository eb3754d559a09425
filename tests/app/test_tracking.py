"""``TrackInfo``: the track events' payload, its keys as the UI and the benches read them."""

from __future__ import annotations

import numpy as np

from app.tracking import TrackInfo

START_KEYS = [
    "object",
    "cameras",
    "points",
    "steps",
    "lost_steps",
    "status",
    "rate_hz",
    "inliers",
    "T_total",
    "searches",
    "turns_applied",
    "missed_frames",
]


class _Found:
    accepted = True

    def summary(self):
        return {"accepted": True, "turn_deg": 90.0}


def test_payload_keys_and_values():
    info = TrackInfo(object="mug", cameras=["left"], points={"left": 40})
    start = info.as_dict()
    assert list(start) == START_KEYS
    assert start["T_total"] == np.eye(4).tolist() and start["status"] == "started"
    info.reason = ""
    info.record_search(_Found())
    out = info.as_dict()
    assert list(out) == [*START_KEYS, "reason", "settle"]
    assert out["searches"] == out["turns_applied"] == 1 and out["settle"]["turn_deg"] == 90.0
    out["points"]["left"] = 0  # a copy: the session's info is not changed through it
    assert info.points == {"left": 40}
