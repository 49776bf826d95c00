"""Tables, findings and figures from the experiments' reports (`distributed.results`,
`distributed.findings`, `distributed.plots`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.config import ConfigError
from distributed import findings, results, specs
from distributed.specs import load_spec
from tests.test_experiments import REACTIVE_SPECS, ROOT, SPECS, write_spec


@pytest.mark.parametrize(
    ("diff", "se", "higher", "alike", "expected"),
    [
        (0.10, 0.02, True, False, "holds"),
        (-0.10, 0.02, True, False, "reversed"),
        (-0.10, 0.02, False, False, "holds"),
        (0.03, 0.02, True, False, "within noise"),
        (0.0, 0.0, True, False, "within noise"),
        (0.01, 0.0, True, False, "no spread"),
        (0.03, 0.02, True, True, "holds"),  # "performs alike": no difference beyond 2 s.e.
        (-0.10, 0.02, True, True, "differs"),
        (0.10, 0.02, True, True, "differs"),
    ],
)
def test_verdict(diff: float, se: float, higher: bool, alike: bool, expected: str) -> None:
    assert findings.verdict(diff, se, higher, alike) == expected


def report(success: list[bool], consistency: float) -> dict[str, Any]:
    rows = [
        {"scenario": f"s:{i}", "success": s, "steps": 10, "reward": 1.0, "log_divergence": 0.0}
        for i, s in enumerate(success)
    ]
    return {"scenarios": rows, "consistency": consistency}


def test_paired_difference_pairs_scenarios_and_averages_seeds() -> None:
    a = [report([True, True, False, True], 1.0), report([True, False, False, True], 2.0)]
    b = [report([False, True, False, False], 4.0)]
    # per scenario: a = 1, 0.5, 0, 1; b = 0, 1, 0, 0 -> differences 1, -0.5, 0, 1
    diff, se, how = findings.paired_difference(a, b, "success_rate")
    assert diff == pytest.approx(0.375) and how == "paired over 4 scenarios"
    assert se == pytest.approx(0.7500 / 2, rel=1e-3)  # sample std of the differences / sqrt(4)
    diff, se, how = findings.paired_difference(a, b, "consistency")
    assert diff == pytest.approx(-2.5) and se == pytest.approx(0.5)  # Welch: only a has a spread


def belief_report(seed: int, consistency: float, offline: float) -> dict[str, Any]:
    measured = {"minADE": 1.0, "score_accuracy": 0.5, "consistency": consistency}
    return {
        **{k: None for k in results.METRICS},
        **measured,
        **{f"offline_{k}": v for k, v in measured.items()},
        "offline_consistency": offline,
        "episodes": 2,
        "suite": "test",
        "scenarios": [],
        "seed": seed,
    }


def test_the_belief_is_compared_with_its_offline_model_within_each_evaluation(tmp_path: Path) -> None:
    spec = load_spec(
        write_spec(tmp_path, {"rows": [{"row": "MCTS + Online update", "policy": "mcts-online"}], "seeds": [0, 1, 2]})
    )
    runs = tmp_path / "runs"
    # seeds 0-2: the belief at 0.4, 0.5 and 0.6 of the offline model's consistency
    for seed, (belief, offline) in enumerate([(2.0, 5.0), (2.0, 4.0), (3.0, 5.0)]):
        d = specs.eval_dir(runs, spec.rows[0], seed)
        d.mkdir(parents=True)
        (d / "report.json").write_text(json.dumps(belief_report(seed, belief, offline)))
    docs = tmp_path / "docs"
    table = results.collect(spec, runs, docs)
    ratios = results.belief_ratios(table, docs)
    assert ratios["MCTS + Online update"]["consistency"] == pytest.approx([0.4, 0.5, 0.6])
    assert ratios["MCTS + Online update"]["minADE"] == pytest.approx([1.0, 1.0, 1.0])
    block = results.markdown_belief(table, ratios)
    assert "| MCTS + Online update | 1.000 / 1.000 (1.00 ± 0.00×) | 2.333 / 4.667 (0.50 ± 0.10×) |" in block
    diff, se, how = findings.same_steps_difference(
        findings.load_raw(docs, table["MCTS + Online update"]), "consistency", "offline_consistency"
    )
    assert diff == pytest.approx(-7 / 3) and how == "paired within 3 evaluations"
    assert se == pytest.approx(float(np.std([-3.0, -2.0, -2.0], ddof=1) / np.sqrt(3)))
    found = findings.check_findings({"table1": table}, docs)
    (claim,) = [f for f in found if f["claim"].startswith("(3) on the same scenes, the belief is more consistent")]
    assert claim["ours"] == pytest.approx([7 / 3, 14 / 3]) and claim["verdict"] == "holds"
    # a row evaluated without its offline model beside it: that claim is not tested
    del table["MCTS + Online update"]["offline_consistency"]
    assert not [f for f in findings.check_findings({"table1": table}, docs) if "more consistent than its" in f["claim"]]


def test_fill_markers_rewrites_only_its_blocks(tmp_path: Path) -> None:
    doc = tmp_path / "R.md"
    doc.write_text("intro\n<!-- table1 -->\nold\n<!-- /table1 -->\nreading \\1 stays\n")
    results.fill_markers(doc, {"table1": "| a \\1 |"})
    assert doc.read_text() == "intro\n<!-- table1 -->\n| a \\1 |\n<!-- /table1 -->\nreading \\1 stays\n"
    with pytest.raises(ConfigError, match="no <!-- table9 -->"):
        results.fill_markers(doc, {"table9": "x"})


def test_collect_refuses_missing_evaluations_unless_told(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path, {"rows": [{"row": "DQN", "policy": "dqn"}], "seeds": [0, 1]}))
    runs = tmp_path / "runs"
    d = specs.eval_dir(runs, spec.rows[0], 0)
    d.mkdir(parents=True)
    fields = {k: 0.5 for k in results.METRICS}
    (d / "report.json").write_text(json.dumps({**fields, "episodes": 3, "suite": "test", "scenarios": []}))
    with pytest.raises(FileNotFoundError, match="dqn-s1"):
        results.collect(spec, runs, tmp_path / "docs")
    table = results.collect(spec, runs, tmp_path / "docs", allow_missing=True)
    assert table["DQN"]["seeds"] == [0] and table["DQN"]["success_rate"] == 0.5
    assert (tmp_path / "docs" / "raw" / "dqn-s0.json").is_file()


def test_the_committed_tables_and_findings_follow_from_the_committed_raw_reports(tmp_path: Path) -> None:
    docs = ROOT / "docs"
    doc = tmp_path / "RESULTS.md"
    doc.write_bytes((docs / "RESULTS.md").read_bytes())
    worlds = [("reactive", REACTIVE_SPECS)]
    if (docs / "results" / "replay" / "raw").is_dir():
        worlds.append(("replay", SPECS))
    for world, world_specs in worlds:
        committed, out = docs / "results" / world, tmp_path / world
        prefix = "reactive/" if world == "reactive" else ""
        args = [*map(str, world_specs), "--raw", str(committed / "raw"), "--out", str(out), "--doc", str(doc)]
        assert results.main([*args, "--blocks", prefix, "--no-plots"]) == 0
        for name in ("table1.json", "table2.json", "table3.json", "findings.json"):
            assert (out / name).read_bytes() == (committed / name).read_bytes(), f"{world}/{name}"
        assert results.main(args) == 2, "the training curves need the runs"
    assert doc.read_bytes() == (docs / "RESULTS.md").read_bytes(), "a generated block of docs/RESULTS.md was edited"


def test_beside_puts_each_claims_verdict_next_to_another_runs(tmp_path: Path) -> None:
    committed = ROOT / "docs" / "results" / "reactive"
    doc = tmp_path / "RESULTS.md"
    doc.write_text((ROOT / "docs" / "RESULTS.md").read_text() + "<!-- reactive/beside -->\n<!-- /reactive/beside -->\n")
    other = json.loads((committed / "findings.json").read_text())
    other[0]["verdict"] = "reversed"  # the other run disagrees on the first claim
    del other[1]  # and never tested the second
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "findings.json").write_text(json.dumps(other))
    args = [*map(str, REACTIVE_SPECS), "--raw", str(committed / "raw"), "--out", str(tmp_path / "reactive")]
    args += ["--doc", str(doc), "--blocks", "reactive/", "--beside", str(tmp_path / "other" / "findings.json")]
    assert results.main([*args, "--no-plots"]) == 0
    block = doc.read_text().split("<!-- reactive/beside -->\n")[1].split("<!-- /reactive/beside -->")[0]
    lines = block.strip().splitlines()
    assert lines[0] == "| Claim | Metric | reactive | other |" and len(lines) == 2 + len(other) + 1
    found = json.loads((committed / "findings.json").read_text())
    first, second = lines[2].split(" | "), lines[3].split(" | ")
    assert first[2].startswith(f"**{found[0]['verdict']}**") and first[3].startswith("**reversed**")
    assert second[3] == "– |"
    # every other row is the run beside itself, metric by metric (one claim is judged on two)
    assert len({f["claim"] for f in found}) < len(found)
    for line in lines[4:]:
        cells = line.split(" | ")
        assert cells[2] == cells[3].removesuffix(" |"), line


def test_fig4_is_drawn_from_the_greedy_probes_where_every_run_has_them(tmp_path: Path) -> None:
    from distributed.plots import training_curves

    # probes start at the first status tick past their due step: 0, ~1000, ~2000 env steps; seed 1
    # of mcts-offline lost its 1000 probe (still running when the next fell due)
    steps = {0: (0, 1012, 2040), 1: (0, 1003, 1998)}
    for policy, base in (("mcts-dqn-offline", 0.5), ("mcts-offline", 0.7)):
        for seed in (0, 1):
            run = tmp_path / "train" / f"{policy}-s{seed}"
            run.mkdir(parents=True)
            rows = [
                {"env_steps": s, "episodes": 10, "success": base + 0.1 * seed, "reward": 100.0 + 10 * i + seed}
                for i, s in enumerate(steps[seed])
                if not (policy == "mcts-offline" and seed == 1 and i == 1)
            ]
            (run / "probes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    curves = training_curves(tmp_path, ["mcts-dqn-offline", "mcts-offline"], (0, 1), tmp_path / "fig4.png", 1000)
    assert curves["source"] == "probes" and curves["env_steps"] == [0.0, 1000.0, 2000.0]
    assert curves["mcts-dqn-offline"]["success"]["mean"] == pytest.approx([0.55] * 3)
    assert curves["mcts-dqn-offline"]["seeds_per_point"] == [2, 2, 2]
    # the lost probe is left out, not interpolated between its neighbours
    assert curves["mcts-offline"]["reward"]["mean"] == pytest.approx([100.5, 110.0, 120.5])
    assert curves["mcts-offline"]["reward"]["std"] == pytest.approx([0.5, 0.0, 0.5])
    assert curves["mcts-offline"]["seeds_per_point"] == [2, 1, 2]
    assert (tmp_path / "fig4.png").stat().st_size > 0


def test_fig5_is_chosen_by_its_rule() -> None:
    from actors.scenarios import Scenario
    from distributed.plots import select_fig5

    def report(*rows: tuple[str, str, int]) -> dict[str, Any]:
        return {"scenarios": [{"scenario": s, "reason": r, "steps": n} for s, r, n in rows]}

    a = report(("merge:1", "arrived", 90), ("roundabout:2", "arrived", 120), ("intersection:3", "collision", 40))
    b = report(("merge:1", "arrived", 95), ("roundabout:2", "timeout", 200), ("intersection:3", "arrived", 80))
    assert select_fig5(a, b) == (Scenario("roundabout", 2), [90, 100, 110])  # the first outcome that differs
    same = report(("merge:1", "arrived", 90), ("roundabout:2", "arrived", 150), ("intersection:3", "collision", 25))
    assert select_fig5(a, same) == (Scenario("roundabout", 2), [90, 100, 110])  # else the largest length gap
    assert select_fig5(report(("merge:1", "collision", 15)), report(("merge:1", "arrived", 60)))[1] == [0, 5]
    with pytest.raises(ValueError, match="share no scenario"):
        select_fig5(a, report(("merge:9", "arrived", 1)))


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("claims: []", "one key, 'findings'"),
        (
            "findings:\n- {claim: c, table: table1, better: a, worse: b, metric: m, higer: true}",
            r"unknown keys \['higer'\]",
        ),
        ("findings:\n- {claim: c, table: table1, better: a, metric: m}", "claim 0 \\('c'\\).*worse"),
    ],
)
def test_a_bad_findings_file_is_a_clear_error(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "findings.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        findings.load_findings(path)


def test_the_shipped_findings_name_rows_of_the_shipped_specs() -> None:
    rows = {load_spec(s).name: {r.name for r in load_spec(s).rows} for s in SPECS}
    claims = findings.load_findings()
    assert claims, "no claims"
    for c in claims:
        assert {c.better, c.worse} <= rows[c.table], c.claim
