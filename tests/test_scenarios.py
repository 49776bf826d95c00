"""Suites, the expert cache and the static-scenario filter."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from actors.expert import MAX_REJECTED_IN_A_ROW, ExpertCache, admitted_scenarios
from actors.scenarios import SUITES_DIR, TEMPLATES, Scenario, Suite, load_suite
from common.config import Config, ConfigError


def test_builtin_suites_have_disjoint_seed_ranges() -> None:
    suites = [load_suite(p.stem) for p in sorted(SUITES_DIR.glob("*.yaml"))]
    assert {s.name for s in suites} >= {"offline", "online", "test"}
    for i, a in enumerate(suites):
        for b in suites[i + 1 :]:
            assert a.seed_stop <= b.seed_start or b.seed_stop <= a.seed_start, (a, b)


def test_candidates_are_reproducible_and_follow_the_weights() -> None:
    suite = load_suite("test")
    first = [suite.candidate(k) for k in range(200)]
    assert first == [suite.candidate(k) for k in range(200)]
    counts = {t: sum(c.template == t for c in first) for t in TEMPLATES}
    assert all(counts[t] > 0 for t in TEMPLATES)
    assert counts["intersection"] > counts["merge"]  # weight 0.4 vs 0.2


def test_a_user_suite_file_works(tmp_path: Path) -> None:
    f = tmp_path / "mine.yaml"
    f.write_text("seeds: [5, 8]\ntemplates: {merge: 1.0, highway: 0}\n")
    suite = load_suite(str(f))
    assert suite.name == "mine" and suite.size == 3
    assert [suite.candidate(k) for k in range(3)] == [Scenario("merge", s) for s in (5, 6, 7)]
    with pytest.raises(IndexError):
        suite.candidate(3)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("seeds: [0, 10]\ntemplates: {parking: 1}\n", "unknown template 'templates.parking'"),
        ("seeds: [10, 0]\ntemplates: {merge: 1}\n", "'seeds' must be [start, stop)"),
        ("seeds: [0, 10]\ntemplates: {merge: -1}\n", "'templates.merge' must be a non-negative number"),
        ("seeds: [0, 10]\ntemplates: {merge: 0}\n", "sum to zero"),
        ("seeds: [0, 10]\ntemplates: {merge: 1}\nextra: 1\n", "unknown key 'extra'"),
    ],
)
def test_bad_suite_files_are_clear_errors(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_suite(str(f))
    assert needle in str(err.value) and str(f) in str(err.value)


def test_unknown_suite_name_lists_the_builtin_ones() -> None:
    with pytest.raises(ConfigError, match="built-in suites: offline, online, test"):
        load_suite("tset")


def test_the_static_filter(smoke_cfg: Config) -> None:
    scenario = Scenario("highway", 900003)
    cache = ExpertCache(smoke_cfg.scenario)
    assert cache.get(scenario).success and cache.admits(scenario)
    strict = dataclasses.replace(smoke_cfg.scenario, min_expert_travel_m=10_000.0)
    assert not ExpertCache(strict).admits(scenario)
    for s in admitted_scenarios(load_suite("test"), 4, cache):
        log = cache.get(s)
        assert log.success and log.travelled_m >= smoke_cfg.scenario.min_expert_travel_m


def test_expert_logs_are_cached_on_disk_and_reused(smoke_cfg: Config, tmp_path: Path) -> None:
    cfg = dataclasses.replace(smoke_cfg.scenario, cache_dir=str(tmp_path))
    scenario = Scenario("highway", 900003)
    first = ExpertCache(cfg).get(scenario)
    path = ExpertCache(cfg).path(scenario)
    assert path.is_file()
    again = ExpertCache(cfg)
    again.sim = None  # type: ignore[assignment]  # a cache hit must not need the simulator
    np.testing.assert_array_equal(again.get(scenario).pose, first.pose)
    # another scenario config keys another cache folder
    other = dataclasses.replace(cfg, max_steps=cfg.max_steps + 1)
    assert ExpertCache(other).path(scenario) != path


def test_a_corrupt_cache_entry_is_recomputed(
    smoke_cfg: Config, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = dataclasses.replace(smoke_cfg.scenario, cache_dir=str(tmp_path))
    scenario = Scenario("highway", 900003)
    good = ExpertCache(cfg).get(scenario)
    path = ExpertCache(cfg).path(scenario)
    path.write_bytes(b"not a zip file")
    recomputed = ExpertCache(cfg).get(scenario)
    np.testing.assert_array_equal(recomputed.pose, good.pose)
    assert "unreadable" in caplog.text


class FakeFilter:
    """Admits exactly the given seeds; counts what it was asked."""

    def __init__(self, seeds: set[int]) -> None:
        self.seeds, self.asked = seeds, 0

    def admits(self, scenario: Scenario) -> bool:
        self.asked += 1
        return scenario.seed in self.seeds


def test_a_suite_whose_last_candidate_completes_the_count_is_admitted() -> None:
    suite = Suite("one", 5, 6, {"merge": 1.0})
    assert [s.seed for s in admitted_scenarios(suite, 1, FakeFilter({5}))] == [5]
    with pytest.raises(ValueError, match="has only 0 admissible scenarios, 1 requested"):
        admitted_scenarios(suite, 1, FakeFilter(set()))


def test_a_filter_nothing_passes_stops_after_a_bounded_number_of_rejections() -> None:
    suite = Suite("wide", 0, 1_000_000, {"merge": 1.0})
    impossible = FakeFilter({3})
    with pytest.raises(ValueError, match=f"{MAX_REJECTED_IN_A_ROW} candidates in a row.*after 1 of 2 admitted"):
        admitted_scenarios(suite, 2, impossible)
    assert impossible.asked == 4 + MAX_REJECTED_IN_A_ROW
