"""Benchmark splits grouped by network type (``int2planner split --by network``)."""

from __future__ import annotations

import json

import pytest

from int2planner.errors import InputError
from int2planner.simulation import splits
from int2planner.simulation.splits import hard_split, network_type, val_split, write_split

IDS = [
    "grid-s9-r000_car_137_00320",
    "grid-s301-r002_car_4_00020",
    "random-s201-r000_car_141_00640",
    "spider-s202-r000_car_25_00500",
    "krems-08ecfb40-r000_car_975_00480",
    "north-bayreuth-1a2b3c4d-r001_car_1_00000",
    "gridlock-1234abcd-r000_car_1_00000",  # an OSM file named gridlock.net.xml
]


def test_network_type_from_the_scenario_id():
    assert [network_type(i) for i in IDS] == ["grid", "grid", "random", "spider", "osm", "osm", "osm"]


def test_val_split_by_network_draws_per_network_type():
    ids = [f"grid-s1-r000_car_{k}_00000" for k in range(10)] + [
        f"krems-0a-r000_car_{k}_00000" for k in range(3)
    ]
    groups = splits.by_network({i: ("stationary_in_traffic",) for i in ids})
    out = val_split(groups, per_type=4, seed=0)
    assert sorted(out) == ["grid", "osm"]
    assert len(out["grid"]) == 4 and set(out["grid"]) <= set(ids[:10])
    assert sorted(out["osm"]) == sorted(ids[10:])  # fewer than per_type: all of them
    assert val_split(groups, per_type=4, seed=0) == out  # fixed by the seed


def test_hard_split_by_network_takes_the_lowest_scores_per_network(tmp_path, monkeypatch):
    per = [
        {"id": "grid-s1-r000_car_1_00000", "score": 0.9, "types": ["stationary_in_traffic"]},
        {"id": "grid-s1-r000_car_2_00000", "score": 0.2, "types": ["stationary_in_traffic"]},
        {"id": "grid-s1-r000_car_3_00000", "score": 0.5, "types": ["stationary_in_traffic"]},
        {"id": "krems-0a-r000_car_1_00000", "score": 1.0, "types": ["stationary_in_traffic"]},
    ]
    failed = [{"id": "krems-0a-r000_car_2_00000", "reason": "x", "types": ["stationary_in_traffic"]}]
    res = tmp_path / "pdm.json"
    res.write_text(
        json.dumps({"planner": "pdm_closed", "mode": "nonreactive", "per_scenario": per, "failed": failed})
    )
    out = write_split("hard", tmp_path, tmp_path / "hard.json", res, per_type=2, by="network")
    assert out["by"] == "network"
    assert out["by_type"] == {
        "grid": ["grid-s1-r000_car_2_00000", "grid-s1-r000_car_3_00000"],
        "osm": ["krems-0a-r000_car_2_00000", "krems-0a-r000_car_1_00000"],  # a failed run scores 0
    }
    # grouped by scenario type as before
    by_type = hard_split({"per_scenario": per, "failed": failed}, per_type=1)
    assert by_type == {"stationary_in_traffic": ["krems-0a-r000_car_2_00000"]}
    with pytest.raises(InputError, match="--by"):
        write_split("hard", tmp_path, tmp_path / "x.json", res, by="city")
