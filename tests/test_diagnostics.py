"""consensus_core.diagnostics: an agent's report as DiagnosticStatus key/values and back, and its level."""

from __future__ import annotations

import pytest

from consensus_core.diagnostics import ERROR, OK, WARN, report_from_values, report_level, report_message, report_values

REPORT = {"agent": "agent3", "run_id": 2**63 + 5, "mode": "realtime", "sample": 412, "done": False,
          "rejected": {"agent1": {"ahead": 216, "foreign_run": 3}, "agent2": {"stale": 1}},
          "topology_rejected": 0, "topology_foreign": 0, "stale_after": 0.5, "stale_uses": {"agent1": 7},
          "max_age": {"agent1": 0.731}, "overruns": 2, "max_lag": 0.0125, "failure": None, "rejoined": None,
          "topology_lost": {"t": 2.25, "segment": 0, "mode": 0, "valid_until": None}, "beta_warning": None}


def test_round_trip_is_exact():
    values = report_values(REPORT)
    assert ("rejected/agent1/ahead", "216") in values and ("run_id", str(2**63 + 5)) in values
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in values)
    assert report_from_values(values) == REPORT
    empty = {"rejected": {}, "stale_uses": {}}
    assert report_from_values(report_values(empty)) == empty


def test_non_finite_numbers_become_null():
    assert report_from_values(report_values({"max_lag": float("inf"), "x": float("nan")})) == {"max_lag": None,
                                                                                           "x": None}


def test_a_key_with_a_slash_is_refused():
    with pytest.raises(ValueError, match="contains '/'"):
        report_values({"rejected": {"a/b": {"stale": 1}}})


def test_levels_and_message():
    assert report_level(REPORT) == WARN
    assert report_message(REPORT) == ("sample 412; 220 messages rejected; 7 ticks with stale data; 2 late ticks; "
                                      "topology manager gone")
    clean = {"sample": 200, "done": True, "rejected": {}, "stale_uses": {}, "overruns": 0}
    assert report_level(clean) == OK and report_message(clean) == "sample 200 (done)"
    failed = {**clean, "failure": "stalled: agent 'agent3' made no progress"}
    assert report_level(failed) == ERROR and report_message(failed) == failed["failure"]
