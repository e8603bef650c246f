"""The paper's two headline claims, checked per (cell, trajectory) on mean values:
1. manipulability ranks C > B > A;  2. the position error of B and of C is below A's.
Strict inequalities of the means as measured: a tie (e.g. C equal to B to every digit) does not pass."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from . import paper_values
from .runs import RunResult


@dataclass
class Claim:
    passed: bool | None  # None: a scenario is missing
    text: str

    def to_json(self) -> dict:
        return {"passed": self.passed, "text": self.text}


def _num(x: float) -> str:
    return f"{x:.4g}"


def _rel(a: float, b: float) -> str:
    return "=" if a == b else (">" if a > b else "<")


def _tie_note(pairs: list[tuple[str, float, str, float]]) -> str:
    """Where two means print alike at 4 digits but differ, say by how much, so a ✗ or ✓ is not a mystery."""
    notes = [f"{na} - {nb} = {a - b:+.2g}" for na, a, nb, b in pairs if a != b and _num(a) == _num(b)]
    return f" ({'; '.join(notes)})" if notes else ""


def rank_claim(m: dict[str, float | None]) -> Claim:
    """m: scenario -> mean m(q)."""
    a, b, c = m.get("A"), m.get("B"), m.get("C")
    if a is None or b is None or c is None:
        missing = ",".join(s for s in "ABC" if m.get(s) is None)
        return Claim(None, f"n/a (no run for {missing})")
    ok = c > b > a
    return Claim(
        ok,
        f"{'✓' if ok else '✗'} C {_num(c)} {_rel(c, b)} B {_num(b)} {_rel(b, a)} A {_num(a)}"
        + _tie_note([("C", c, "B", b), ("B", b, "A", a)]),
    )


def ranking_claim(m: dict[str, float | None], order: str = "DCBA") -> Claim:
    """Mean m strictly descending in ``order`` (scenario D's ranking D > C > B > A); the text marks each pair
    that fails with ✗ and skips scenarios without a run."""
    present = [(s, v) for s in order if (v := m.get(s)) is not None]
    if len(present) < 2 or order[0] not in dict(present):
        return Claim(None, f"n/a (no run for {','.join(s for s in order if m.get(s) is None)})")
    parts, ok, pairs = [f"{present[0][0]} {_num(present[0][1])}"], True, []
    for (na, a), (nb, b) in itertools.pairwise(present):
        good = a > b
        ok &= good
        parts.append(f"{_rel(a, b)}{'' if good else ' ✗'} {nb} {_num(b)}")
        pairs.append((na, a, nb, b))
    return Claim(ok, f"{'✓' if ok else '✗'} " + " ".join(parts) + _tie_note(pairs))


def below_a_claim(err: dict[str, float | None], scenario: str) -> Claim:
    """err: scenario -> mean position error [mm]; is scenario's below A's?"""
    x, a = err.get(scenario), err.get("A")
    if x is None or a is None:
        return Claim(None, f"n/a (no run for {'A' if a is None else scenario})")
    ok = x < a
    return Claim(
        ok, f"{'✓' if ok else '✗'} {scenario} {_num(x)} {_rel(x, a)} A {_num(a)}" + _tie_note([(scenario, x, "A", a)])
    )


def check(runs: dict[str, RunResult | None]) -> dict[str, Claim]:
    """runs: scenario -> run (or None)."""
    m = {s: (r.metrics["manipulability"]["mean"] if r else None) for s, r in runs.items()}
    err = {s: (r.metrics["pos_err_mm"]["mean"] if r else None) for s, r in runs.items()}
    out = {"m_C>B>A": rank_claim(m), "pos_B<A": below_a_claim(err, "B"), "pos_C<A": below_a_claim(err, "C")}
    if m.get("D") is not None:
        out["m_D>C>B>A"] = ranking_claim(m)
    return out


def check_paper(cell: str, trajectory: str) -> dict[str, Claim] | None:
    """The same checks on the paper's own table, where it has one."""
    rows = {s: paper_values.paper_row(cell, trajectory, s) for s in "ABC"}
    present = {s: row for s, row in rows.items() if row is not None}
    if len(present) < len(rows):
        return None
    m: dict[str, float | None] = {s: row["manipulability"].mean for s, row in present.items()}
    err: dict[str, float | None] = {s: row["pos_err_mm"].mean for s, row in present.items()}
    return {"m_C>B>A": rank_claim(m), "pos_B<A": below_a_claim(err, "B"), "pos_C<A": below_a_claim(err, "C")}
