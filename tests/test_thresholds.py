"""The thresholds saved beside an observer (:mod:`kkl_fdi.thresholds`): their reader and writer, and the
front door that builds a detector from them (:meth:`kkl_fdi.fdi.Detector.from_saved`)."""
import json

import pytest

from kkl_fdi import thresholds as th


def test_pick_a_calibration_or_refuse_with_the_list():
    vals = {"calibrations": {"1": {"false_alarms_per_day": 1.0}, "0.1": {"false_alarms_per_day": 0.1}},
            "default": "1"}
    assert th.pick(vals, None)[0] == "1"
    assert th.pick(vals, 0.1)[0] == "0.1"
    with pytest.raises(ValueError, match=r"^false_alarms_per_day: .*saved: 0.1, 1"):
        th.pick(vals, 5.0)


def test_a_section_is_written_beside_an_observer_only_and_read_back_checked(tmp_path):
    with pytest.raises(ValueError, match="^directory:"):
        th.save_thresholds(tmp_path / "nowhere", "detection", {}, {})
    with pytest.raises(ValueError, match="^section:"):
        th.thresholds_path(tmp_path, "weekly")
    d = tmp_path / "obs"
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"weights_sha256": "a" * 64}))
    th.save_thresholds(d, "isolation", {"r_delta": 3.0, "t_c": 2.5}, {"observer": {"weights_sha256": "a" * 64}})
    assert th.read_thresholds(d, "isolation")["values"] == {"r_delta": 3.0, "t_c": 2.5}
    (d / "config.json").write_text(json.dumps({"weights_sha256": "b" * 64}))     # the observer was retrained
    with pytest.raises(ValueError, match="^thresholds: .*other weights"):
        th.load_thresholds(d, "isolation")
    th.thresholds_path(d, "daily").write_text("{not json")
    with pytest.raises(ValueError, match="^thresholds: .*not a thresholds file"):
        th.read_thresholds(d, "daily")
