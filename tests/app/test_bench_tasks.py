"""``graspsplats bench tasks``' figures from its trials: every row's rate with its n and
Wilson interval, failures by stage, lost connections counted in the rate and shown apart,
the scene-follows rates and the planning times. (The bench itself scans, builds and runs
the operator's tasks on franky-sim: minutes per arrangement on 2 cores, so it is run as a
benchmark, not in the suite.)"""

from __future__ import annotations

import pytest

from app.benches.tasks import ROWS, Trial, summary, table_rows


def _trials() -> list[Trial]:
    lost = "lost the connection to the FR3 at 127.0.0.2 (libfranka: UDP receive: Timeout)"
    return [
        Trial(10, "place_at", True, "done", follow=[{"centroid_error_m": 0.004, "iou": 0.97}]),
        Trial(11, "place_at", False, "place", "the mug landed 3.1 cm off"),
        Trial(12, "place_at", False, "grasp", lost),
        Trial(10, "place_on", True, "done", follow=[{"centroid_error_m": 0.02, "iou": 0.8}]),
        Trial(10, "drawer", True, "done"),
        Trial(11, "drawer", False, "plan", "no handle grasp closes across the bar"),
        Trial(10, "chain", False, "place", "the mug rests on drawer/frame"),
        Trial(11, "place_at", True, "done", plan_place_s=[0.12, 0.2]),
    ]


def test_rates_intervals_and_failures_per_row():
    sm = summary(_trials(), ROWS)
    pa = sm["place_at"]
    assert (pa["trials"], pa["successes"]) == (4, 2) and pa["rate"] == pytest.approx(0.5)
    lo, hi = pa["ci95"]
    assert 0.0 < lo < 0.5 < hi < 1.0
    assert pa["failed_at"] == {"place": 1, "grasp": 1}
    # The lost connection counts against the rate; the rate without it is shown beside.
    assert pa["infrastructure_failures"] == 1
    assert pa["without_infrastructure"]["trials"] == 3
    assert sm["drawer"]["rate"] == pytest.approx(0.5) and sm["chain"]["rate"] == 0.0
    fc, fi = sm["follow_centroid"], sm["follow_iou"]
    assert (fc["trials"], fc["successes"]) == (2, 1)  # 4 mm within 1 cm, 2 cm not
    assert (fi["trials"], fi["successes"]) == (2, 1)
    assert sm["plan_place_s"]["n"] == 2


def test_the_table_names_each_row_and_what_it_missed():
    rows = table_rows(summary(_trials(), ROWS), ROWS)
    text = "\n".join(" | ".join(str(c) for c in r) for r in rows)
    assert "pick-and-place to a clicked point (mug grasped whole) | 50.0 % (2/4" in text
    assert "… without 1 lost-connection failure(s)" in text
    assert "scene follows: centroid <= 1 cm (median 1.20 cm, max 2.00 cm)" in text
    assert "planning a place (query + spot + reach + plan) | median 0.160 s" in text
    assert text.count("| no") >= 3  # place_at, drawer, chain miss their targets
    by_handle = table_rows(summary(_trials(), ROWS), ROWS, "handle")
    assert by_handle[0][0] == "pick-and-place to a clicked point (mug by its handle)"
