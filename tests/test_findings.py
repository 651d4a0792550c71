"""The paper's findings checked on report data (``experiments.findings``), on made-up numbers
whose verdicts are known."""

from __future__ import annotations

from madrl_fast.experiments import findings, report


def stats(mean, stderr=1.0):
    return {"mean": mean, "stderr": stderr, "episodes": 100}


def group(labels, mean, *, heuristic=None, random=0.0, stderr=1.0):
    return {
        "labels": labels,
        "policy": None if mean is None else stats(mean, stderr),
        "heuristic": None if heuristic is None else stats(heuristic),
        "random": None if random is None else stats(random),
    }


def verdicts(data):
    return [(f["claim"].split(":")[0], f["holds"]) for f in findings.check(data)]


def test_table2_local_against_global_per_task():
    data = {
        "experiment": "table2",
        "groups": [
            group({"task": "pursuit", "reward": "global"}, 8.0),
            group({"task": "pursuit", "reward": "local"}, 12.0),
            group({"task": "multiwalker", "reward": "global"}, 20.0),
            group({"task": "multiwalker", "reward": "local"}, 5.0),
            group({"task": "multiant", "reward": "global"}, 480.0),
            group({"task": "multiant", "reward": "local"}, None),
        ],
    }
    assert verdicts(data) == [("Pursuit", True), ("Multi-Walker", False), ("Multi-Ant", None)]
    pursuit = findings.check(data)[0]
    assert "paper 12.1 vs 8.1" in pursuit["claim"]
    # gap 4 against 2 * sqrt(1 + 1) = 2.83: beyond the noise
    assert "gap +4.00, more than 2 s.e. of the gap (2.83)" in pursuit["detail"]
    assert pursuit["clear"] is True
    # the same gap with larger errors (2 * sqrt(4 + 4) = 5.66): the verdict stands, within noise
    for g in data["groups"][:2]:
        g["policy"]["stderr"] = 2.0
    pursuit = findings.check(data)[0]
    assert (pursuit["holds"], pursuit["clear"]) == (True, False)
    assert findings.check(data)[2]["clear"] is None  # undecided


def test_table4_ranking_against_the_papers():
    # Pursuit in the paper: PS-A3C > PS-TRPO > PS-DQN; Multi-Walker: PS-TRPO > PS-A3C > PS-DDPG
    paper_order = {"PS-A3C": 30.0, "PS-TRPO": 20.0, "PS-DQN/DDPG": 10.0}
    swapped = paper_order
    groups = [group({"task": "pursuit", "method": m}, v) for m, v in paper_order.items()]
    groups += [group({"task": "multiwalker", "method": m}, v) for m, v in swapped.items()]
    # Waterworld has no paper number for PS-DQN/DDPG: only PS-TRPO against PS-A3C counts
    groups += [
        group({"task": "waterworld", "method": "PS-DQN/DDPG"}, 99.0),
        group({"task": "waterworld", "method": "PS-A3C"}, 5.0),
        group({"task": "waterworld", "method": "PS-TRPO"}, 6.0),
    ]
    data = {"experiment": "table4", "groups": groups}
    result = verdicts(data)
    assert result == [("Pursuit", True), ("Multi-Walker", False), ("Waterworld", True)]
    # every adjacent gap of 10 is clear; Waterworld's 1.0 (2 s.e. 2.83) is not
    assert [f["clear"] for f in findings.check(data)] == [True, True, False]


def fig2_data(values, random=0.0):
    """values: {(task, scheme, policy): mean}; every group's random policy scores ``random``."""
    return {
        "experiment": "fig2",
        "groups": [
            group({"task": t, "scheme": s, "policy": p}, v, random=random)
            for (t, s, p), v in values.items()
        ],
    }


def test_fig2_sharing_ahead_and_the_best_architecture():
    values = {
        ("pursuit", "centralized", "mlp"): 1.0,
        ("pursuit", "concurrent", "mlp"): 2.0,
        ("pursuit", "concurrent", "gru"): 3.0,
        ("pursuit", "shared", "mlp"): 4.0,
        ("pursuit", "shared", "gru"): 5.0,
        # Waterworld: concurrent ahead of shared, and the GRU (not the MLP) best
        ("waterworld", "concurrent", "mlp"): 6.0,
        ("waterworld", "concurrent", "gru"): 7.0,
        ("waterworld", "shared", "mlp"): 4.0,
        ("waterworld", "shared", "gru"): 5.0,
    }
    assert verdicts(fig2_data(values)) == [
        ("Pursuit", True),  # sharing ahead for the MLP and the GRU
        ("Pursuit", True),  # GRU best in both schemes that ran two policies
        ("Waterworld", False),
        ("Waterworld", False),
    ]
    detail = findings.check(fig2_data(values))[0]["detail"]
    assert detail.startswith("MLP: shared 4.00 ± 1.00 > concurrent 2.00 ± 1.00 > centralized")
    # the GRU best in one scheme but not in the other: the claim fails
    values[("pursuit", "concurrent", "mlp")] = 3.5
    assert verdicts(fig2_data(values))[1] == ("Pursuit", False)
    # ... by 0.5, and the winner's lead (3.5 vs 3.0) is what the verdict rests on: within noise
    assert findings.check(fig2_data(values))[1]["clear"] is False
    # the MLP far ahead in the concurrent scheme: the claim fails beyond noise, although the
    # shared scheme's GRU lead (5 vs 4, 2 s.e. 2.83) that holds is within it
    values[("pursuit", "concurrent", "mlp")] = 9.0
    gru_best = findings.check(fig2_data(values))[1]
    assert (gru_best["holds"], gru_best["clear"]) == (False, True)
    # ... and the GRU behind the CNN, with the MLP's lead over the CNN within noise: what
    # counts is the winner against the GRU (9 vs 3), not against the runner-up (9 vs 8.5)
    values[("pursuit", "concurrent", "cnn")] = 8.5
    gru_best = findings.check(fig2_data(values))[1]
    assert (gru_best["holds"], gru_best["clear"]) == (False, True)
    # sharing: fails for the MLP beyond noise (concurrent 9 vs shared 4), holds for the GRU
    sharing = findings.check(fig2_data(values))[0]
    assert (sharing["holds"], sharing["clear"]) == (False, True)


def test_fig2_compares_returns_less_the_random_policys():
    data = fig2_data({("pursuit", "concurrent", "mlp"): 2.0, ("pursuit", "shared", "mlp"): 4.0})
    data["groups"][0]["random"] = stats(-5.0)  # concurrent's 2.0 is 7.0 above its random policy
    assert verdicts(data)[0] == ("Pursuit", False)


def test_fig2_waits_for_every_cell():
    values = {("multiant", "concurrent", "mlp"): 2.0, ("multiant", "shared", "mlp"): None}
    result = findings.check(fig2_data(values))
    assert [f["holds"] for f in result] == [None, None]
    assert "no finished seed yet: shared mlp" in result[0]["detail"]


def test_fig4_the_cnn_alone_beats_the_heuristic():
    def data(mlp, gru, cnn):
        return {
            "experiment": "fig4",
            "groups": [
                group({"task": "pursuit-large", "policy": p}, v, heuristic=10.0)
                for p, v in (("mlp", mlp), ("gru", gru), ("cnn", cnn))
            ],
        }

    assert verdicts(data(5.0, 8.0, 12.0)) == [("Large Pursuit", True)]
    assert findings.check(data(5.0, 8.0, 12.0))[0]["clear"] is False  # 8 vs 10: 2 < 2.83
    assert findings.check(data(5.0, 6.0, 14.0))[0]["clear"] is True
    assert verdicts(data(11.0, 8.0, 12.0)) == [("Large Pursuit", False)]  # the MLP beats it too
    assert verdicts(data(5.0, 8.0, 9.0)) == [("Large Pursuit", False)]
    assert verdicts(data(5.0, 8.0, None)) == [("Large Pursuit", None)]


def test_fig6_curriculum_at_ten_and_the_drop_from_two():
    def data(curriculum, fixed):
        points = [{"method": "curriculum", "n_walkers": n, **stats(v)} for n, v in curriculum]
        points += [{"method": "fixed n", "n_walkers": n, **stats(v)} for n, v in fixed]
        return {"experiment": "fig6", "groups": [], "points": points}

    # curriculum: 20 -> 10 (drop 10); fixed: 30 -> 0 (drop 30)
    assert [f["holds"] for f in findings.check(data([(2, 20), (10, 10)], [(2, 30), (10, 0)]))] == [
        True,
        True,
    ]
    # curriculum below the fixed policy at 10, and falling more
    result = findings.check(data([(2, 40), (10, -5)], [(2, 30), (10, 0)]))
    assert [f["holds"] for f in result] == [False, False]
    assert "drop 2→10: curriculum 45.00 ± 1.41, fixed n 30.00 ± 1.41" in result[1]["detail"]
    assert [f["holds"] for f in findings.check(data([(2, 20)], [(2, 30), (10, 0)]))] == [None] * 2
    # a variant curriculum gets its own two findings
    both = data([(2, 20), (10, 10)], [(2, 30), (10, 0)])
    both["points"] += [
        {"method": "curriculum, 5 trials a round", "n_walkers": n, **stats(v)}
        for n, v in ((2, 5), (10, -5))
    ]
    result = findings.check(both)
    assert [f["holds"] for f in result] == [True, True, False, True]
    assert "the policy of the curriculum, 5 trials a round at 10 walkers" in result[2]["claim"]


def test_experiments_without_findings_and_the_markdown():
    assert findings.check({"experiment": "table3", "groups": []}) == []
    assert findings.markdown([]) == []
    lines = findings.markdown(
        [
            {"claim": "A: x", "holds": True, "clear": True, "detail": "d1"},
            {"claim": "B: y", "holds": False, "clear": True, "detail": "d2"},
            {"claim": "C: z", "holds": None, "clear": None, "detail": "d3"},
            {"claim": "D: w", "holds": True, "clear": False, "detail": "d4"},
            {"claim": "E: v", "holds": False, "clear": False, "detail": "d5"},
        ]
    )
    assert lines[-5:] == [
        "- **holds**: A: x. d1.",
        "- **does not hold**: B: y. d2.",
        "- *not decided yet*: C: z. d3.",
        "- **holds, within noise**: D: w. d4.",
        "- **does not hold, within noise**: E: v. d5.",
    ]


def test_the_report_carries_the_findings():
    data = {
        "experiment": "table2",
        "title": "T",
        "command": None,
        "missing": [],
        "groups": [
            {
                **group({"task": "pursuit", "reward": r}, v),
                "seeds": [],
                "unfinished_seeds": [],
                "budget_minutes": 20.0,
                "paper": None,
            }
            for r, v in (("global", 8.0), ("local", 12.0))
        ],
    }
    data["findings"] = findings.check(data)
    text = report.markdown(data)
    assert "- **holds**: Pursuit: the local reward trains better than the global one" in text
