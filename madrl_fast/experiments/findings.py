"""The paper's qualitative findings (spec 5.8), checked on an experiment's numbers.

Each check reads the report's data (``report.collect``) and returns :class:`Finding`\\ s: the
claim as the paper makes it, whether our numbers agree (None while a cell it needs has no
finished seed), and the numbers behind the verdict.  A comparison of two means also says
whether their gap is more than twice the standard error of the difference
(``sqrt(se_a² + se_b²)``), and a verdict resting on any gap that is not (``clear`` False) is
written "within noise": two seeds' noise could flip it.  A claim over several comparisons (Fig.
2: every policy, every scheme) holds when each of them does, and then rests on all their gaps;
it fails when one of them fails, and then rests on the failing ones: it is beyond noise when at
least one of those is.

Fig. 2 compares returns normalised by the random policy's (as the figure draws them); the
other experiments compare the global returns as reported.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from madrl_fast.experiments.definitions import PAPER_TABLE2, PAPER_TABLE4, SCHEMES, TASK_NAMES


@dataclass(frozen=True)
class Finding:
    claim: str
    holds: bool | None
    """True or False on our numbers; None while a cell the claim needs is unfinished."""
    detail: str
    clear: bool | None = None
    """Whether the verdict is beyond noise (None while undecided): every gap it rests on is
    more than 2 s.e. of the gap, or for a failed claim over several comparisons, one of the
    failing ones is (module docstring)."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "claim": self.claim, "holds": self.holds, "clear": self.clear, "detail": self.detail
        }  # fmt: skip


@dataclass(frozen=True)
class _Value:
    mean: float
    stderr: float  # 0 where there is a single episode

    def text(self) -> str:
        return f"{self.mean:.2f} ± {self.stderr:.2f}"


def _value(stats: dict[str, Any] | None, minus: dict[str, Any] | None = None) -> _Value | None:
    """A group's number (``report._pooled``), less ``minus``'s mean when given."""
    if stats is None:
        return None
    offset = 0.0 if minus is None else minus["mean"]
    return _Value(stats["mean"] - offset, stats["stderr"] or 0.0)


def _two_se(a: _Value, b: _Value) -> float:
    return 2 * math.hypot(a.stderr, b.stderr)


def _beyond(a: _Value, b: _Value) -> bool:
    """Whether the gap between ``a`` and ``b`` is more than twice its standard error."""
    return abs(a.mean - b.mean) > _two_se(a, b)


def _margin(a: _Value, b: _Value) -> str:
    """``a`` against ``b``: the gap and how it compares with twice its standard error."""
    size = "more" if _beyond(a, b) else "less"
    return f"gap {a.mean - b.mean:+.2f}, {size} than 2 s.e. of the gap ({_two_se(a, b):.2f})"


def _task(task: str) -> str:
    return TASK_NAMES.get(task, task)


def _groups(data: dict[str, Any], **labels: str) -> list[dict[str, Any]]:
    return [g for g in data["groups"] if all(g["labels"].get(k) == v for k, v in labels.items())]


def _tasks(data: dict[str, Any]) -> list[str]:
    return list(dict.fromkeys(g["labels"]["task"] for g in data["groups"]))


def _verdict(comparisons: list[tuple[bool, bool]]) -> tuple[bool, bool]:
    """``(holds, clear)`` of a claim made of ``(holds, beyond noise)`` comparisons: it holds
    when all hold, and is clear when all are, or (failing) when one failing comparison is."""
    holds = all(h for h, _ in comparisons)
    if holds:
        return True, all(c for _, c in comparisons)
    return False, any(c for h, c in comparisons if not h)


def _ranking(named: dict[str, _Value]) -> str:
    order = sorted(named, key=lambda n: named[n].mean, reverse=True)
    return " > ".join(f"{n} {named[n].text()}" for n in order)


def _unfinished(names: list[str]) -> str:
    return "no finished seed yet: " + ", ".join(names)


def table2(data: dict[str, Any]) -> list[Finding]:
    """The local reward trains better than the global one (the paper's Table 2, every task)."""
    out = []
    for task in _tasks(data):
        values = {}
        for reward in ("local", "global"):
            match = _groups(data, task=task, reward=reward)
            values[reward] = _value(match[0]["policy"]) if match else None
        paper = (PAPER_TABLE2.get((task, "local")), PAPER_TABLE2.get((task, "global")))
        claim = f"{_task(task)}: the local reward trains better than the global one"
        claim += f" (paper {paper[0]:g} vs {paper[1]:g})" if None not in paper else ""
        local, glob = values["local"], values["global"]
        if local is None or glob is None:
            missing = [f"{r} reward" for r, v in values.items() if v is None]
            out.append(Finding(claim, None, _unfinished(missing)))
            continue
        detail = f"local {local.text()} vs global {glob.text()}: {_margin(local, glob)}"
        out.append(Finding(claim, local.mean > glob.mean, detail, _beyond(local, glob)))
    return out


def table4(data: dict[str, Any]) -> list[Finding]:
    """Per task, the learners rank as the paper's numbers rank them (methods the paper has a
    number for)."""
    out = []
    for task in _tasks(data):
        paper = {
            g["labels"]["method"]: PAPER_TABLE4[(task, g["labels"]["method"])][0]
            for g in _groups(data, task=task)
            if PAPER_TABLE4.get((task, g["labels"]["method"])) is not None
        }
        if len(paper) < 2:
            continue
        paper_order = sorted(paper, key=paper.get, reverse=True)
        claim = f"{_task(task)}: the learners rank as in the paper, " + " > ".join(
            f"{m} ({paper[m]:g})" for m in paper_order
        )
        ours = {m: _value(_groups(data, task=task, method=m)[0]["policy"]) for m in paper}
        missing = [m for m, v in ours.items() if v is None]
        if missing:
            out.append(Finding(claim, None, _unfinished(missing)))
            continue
        our_order = sorted(ours, key=lambda m: ours[m].mean, reverse=True)
        detail = "ours: " + _ranking(ours)
        pairs = list(zip(our_order, our_order[1:], strict=False))
        close = [f"{a} vs {b}: {_margin(ours[a], ours[b])}" for a, b in pairs]
        clear = all(_beyond(ours[a], ours[b]) for a, b in pairs)
        detail += "; " + "; ".join(close)
        out.append(Finding(claim, our_order == paper_order, detail, clear))
    return out


# Spec 5.8: the paper's best policy architecture per task (Fig. 2).
FIG2_BEST_POLICY = {"pursuit": "gru", "waterworld": "mlp", "multiwalker": "gru", "multiant": "gru"}


def fig2(data: dict[str, Any]) -> list[Finding]:
    """Parameter sharing ahead of the concurrent and centralized schemes (for every policy both
    ran), and the paper's best architecture ahead in every scheme that ran more than one."""
    out = []
    for task in _tasks(data):
        groups = _groups(data, task=task)
        norm: dict[tuple[str, str], _Value | None] = {
            (g["labels"]["scheme"], g["labels"]["policy"]): (
                _value(g["policy"], g["random"]) if g["random"] else None
            )
            for g in groups
        }
        missing = [f"{s} {p}" for (s, p), v in norm.items() if v is None]
        policies = list(dict.fromkeys(p for _, p in norm))

        claim = f"{_task(task)}: parameter sharing is ahead of the concurrent and centralized"
        claim += " schemes"
        if missing:
            out.append(Finding(claim, None, _unfinished(missing)))
        else:
            comparisons, parts = [], []
            for policy in policies:
                ran = {s: norm[(s, policy)] for s in SCHEMES if (s, policy) in norm}
                if "shared" not in ran or len(ran) < 2:
                    continue
                best_other = max((s for s in ran if s != "shared"), key=lambda s: ran[s].mean)
                shared, other = ran["shared"], ran[best_other]
                comparisons.append((shared.mean > other.mean, _beyond(shared, other)))
                parts.append(
                    f"{policy.upper()}: " + _ranking(ran)
                    + f" (shared vs {best_other}: {_margin(shared, other)})"
                )  # fmt: skip
            detail = "; ".join(parts) or "no policy ran under two schemes"
            holds, clear = _verdict(comparisons) if parts else (None, None)
            out.append(Finding(claim, holds, detail, clear))

        best = FIG2_BEST_POLICY.get(task)
        if best is None:
            continue
        claim = f"{_task(task)}: the {best.upper()} policy is the best architecture"
        if missing:
            out.append(Finding(claim, None, _unfinished(missing)))
            continue
        comparisons, parts = [], []
        for scheme in SCHEMES:
            ran = {p.upper(): norm[(scheme, p)] for p in policies if (scheme, p) in norm}
            if best.upper() not in ran or len(ran) < 2:
                continue
            first, second = sorted(ran, key=lambda p: ran[p].mean, reverse=True)[:2]
            # the best's lead over the runner-up, or the winner's lead over the paper's best
            behind = second if first == best.upper() else best.upper()
            comparisons.append((first == best.upper(), _beyond(ran[first], ran[behind])))
            parts.append(f"{scheme}: " + _ranking(ran))
        detail = "; ".join(parts) or "no scheme ran two policies"
        holds, clear = _verdict(comparisons) if parts else (None, None)
        out.append(Finding(claim, holds, detail, clear))
    return out


def fig4(data: dict[str, Any]) -> list[Finding]:
    """The CNN is what beats the heuristic on the large Pursuit task (the MLP and GRU do not)."""
    claim = "Large Pursuit: the CNN policy beats the heuristic, the MLP and GRU policies do not"
    values = {g["labels"]["policy"]: _value(g["policy"]) for g in data["groups"]}
    missing = [p for p, v in values.items() if v is None]
    heuristics = [g["heuristic"] for g in data["groups"] if g["heuristic"]]
    if missing or not heuristics or "cnn" not in values:
        return [Finding(claim, None, _unfinished(missing or ["the heuristic's evaluation"]))]
    heuristic = _value(heuristics[0])
    holds = all((v.mean > heuristic.mean) == (p == "cnn") for p, v in values.items())
    detail = "; ".join(
        f"{p.upper()} {v.text()} vs heuristic {heuristic.text()}: {_margin(v, heuristic)}"
        for p, v in values.items()
    )
    clear = all(_beyond(v, heuristic) for v in values.values())
    return [Finding(claim, holds, detail, clear)]


def fig6(data: dict[str, Any]) -> list[Finding]:
    """For each curriculum (the paper's, and any variant): its policy at 10 walkers beats the
    policy trained at 10, and its return falls less from 2 to 10 walkers than the fixed-n
    policies' (each trained at its own n)."""
    points = {(p["method"], p["n_walkers"]): _Value(p["mean"], p["stderr"] or 0.0)
              for p in data.get("points", [])}  # fmt: skip
    methods = list(dict.fromkeys(m for m, _ in points if m.startswith("curriculum")))
    out = []
    for method in methods or ["curriculum"]:
        out += _fig6_curriculum(points, method)
    return out


def _fig6_curriculum(points: dict[tuple[str, int], _Value], method: str) -> list[Finding]:
    lo, hi = 2, 10
    need = [(m, n) for m in (method, "fixed n") for n in (lo, hi)]
    missing = [f"{m} at {n} walkers" for m, n in need if (m, n) not in points]
    who = "the curriculum policy" if method == "curriculum" else f"the policy of the {method}"
    claims = (
        f"Multi-Walker: {who} at {hi} walkers beats the policy trained at {hi}",
        f"Multi-Walker: {who} loses less return from {lo} to {hi} walkers than the fixed-n "
        "policies",
    )
    if missing:
        return [Finding(c, None, _unfinished(missing)) for c in claims]
    cur_hi, fix_hi = points[(method, hi)], points[("fixed n", hi)]
    first = Finding(
        claims[0], cur_hi.mean > fix_hi.mean,
        f"curriculum {cur_hi.text()} vs fixed {fix_hi.text()}: {_margin(cur_hi, fix_hi)}",
        _beyond(cur_hi, fix_hi),
    )  # fmt: skip
    drops = {
        m: _Value(points[(m, lo)].mean - points[(m, hi)].mean,
                  math.hypot(points[(m, lo)].stderr, points[(m, hi)].stderr))
        for m in (method, "fixed n")
    }  # fmt: skip
    second = Finding(
        claims[1], drops[method].mean < drops["fixed n"].mean,
        f"drop {lo}→{hi}: curriculum {drops[method].text()}, fixed n "
        f"{drops['fixed n'].text()}: {_margin(drops[method], drops['fixed n'])}",
        _beyond(drops[method], drops["fixed n"]),
    )  # fmt: skip
    return [first, second]


CHECKS: dict[str, Callable[[dict[str, Any]], list[Finding]]] = {
    "table2": table2,
    "table4": table4,
    "fig2": fig2,
    "fig4": fig4,
    "fig6": fig6,
}


def check(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The findings of the experiment in ``data`` (none for one the paper draws none from)."""
    checker = CHECKS.get(data["experiment"])
    return [] if checker is None else [f.as_dict() for f in checker(data)]


def markdown(findings: list[dict[str, Any]]) -> list[str]:
    """The report's lines on the findings (none when there are none)."""
    if not findings:
        return []
    verdicts = {True: "holds", False: "does not hold"}
    lines = ["", "The paper's findings, checked on these numbers:", ""]
    for f in findings:
        if f["holds"] is None:
            verdict = "*not decided yet*"
        else:  # "within noise": a gap it rests on is less than 2 s.e. (module docstring)
            noise = ", within noise" if f.get("clear") is False else ""
            verdict = f"**{verdicts[f['holds']]}{noise}**"
        lines.append(f"- {verdict}: {f['claim']}. {f['detail']}.")
    return lines
