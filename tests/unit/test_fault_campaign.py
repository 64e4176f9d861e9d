"""``hil-gateway faults``: a small subset of the fault campaign (the whole matrix is in the README), each
fault detected, the robot resumed and tracking within the paper's Test 1 bounds afterwards."""

from __future__ import annotations

import json

from hil_gateway.cli import main
from hil_gateway.hil.faults import TEST1_BOUNDS

ROWS = ("drive_spoofed", "zenoh_garbage", "gateway_sigterm")


def test_a_subset_of_the_fault_campaign(tmp_path, capsys):
    assert main(["faults", "--out", str(tmp_path), "--only", ",".join(ROWS)]) == 0, capsys.readouterr().out
    doc = json.loads((tmp_path / "faults.json").read_text())
    rows = {r["fault"]: r for r in doc["rows"]}
    assert list(rows) == list(ROWS) and doc["settings"]["plant"] == "ideal"
    for r in rows.values():
        assert r["detected"] and r["recovered"], r
        err = r["max_error_after_resume_m"]
        assert err["x"] <= TEST1_BOUNDS[0] and err["y"] <= TEST1_BOUNDS[1], r
        assert r["max_yaw_error_after_resume_deg"] <= TEST1_BOUNDS[2] and r["within_bounds"], r
        assert r["errors_on"] == "plant" and r["tracks_again"], r
    spoof = rows["drive_spoofed"]
    assert spoof["stop_reasons"] == ["can:duplicate_producer:drive1.status"]
    assert 0.0 < spoof["reaction_s"] <= 0.1  # duplicate_limit (3) periods
    assert spoof["counters"]["duplicate_tpdo"] >= 3
    garbage = rows["zenoh_garbage"]
    assert garbage["stop_reasons"] == ["perception_lost"] and garbage["reaction_s"] <= 0.2
    assert garbage["counters"]["obstacle_rejects"] >= 10
    term = rows["gateway_sigterm"]
    assert term["detected_by"].startswith("shutdown") and "restarted" in term["lost"]
    assert term["resume_s"] > term["reaction_s"] + 2.0  # the restarted service started up and ran
    table = (tmp_path / "faults.md").read_text()
    assert all(f"| {name} | yes" in table for name in ROWS)
