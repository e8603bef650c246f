"""A chunk's planner messages decoded a channel at a time into the numbers the report reads, checked as the
message models check them.

Validating a message into its pydantic model (every field, nested models built) was most of the report's time
on an hour's log: 4-13 µs a message, three times what parsing its JSON costs. Here a channel's messages of one
chunk are parsed by pydantic-core's own JSON parser (``from_json``, NaN and infinities refused as the models
refuse them), and only the fields the report reads are taken and checked, a batch at a time: integers that are
counts (``int``, 0 to 2^63-1), floats that are finite JSON floats, names that are strings within their length,
scenarios and kept-step kinds among the models' values, lists within their lengths. A batch any of whose
messages is not so (a field missing, an integer where a float goes, a value out of range, JSON that does not
parse) goes through the models message by message instead, exactly as before, and what does not validate is
counted as not decoded; so a message is measured with the values its model would hold. What this reading does
not check are the fields it does not read (a command's dq, a diagnostics' residuals): a message whose only
fault is there is measured, where the in-memory reading (``analysis.runs``) skips it.
"""

from __future__ import annotations

from itertools import chain
from typing import get_args

import numpy as np
from pydantic_core import from_json

from schemas.bounds import INT64_MAX, MAX_ARMS, MAX_JOINTS, MAX_NAME_LENGTH
from schemas.options import ManipStep, RunScenario

SCENARIOS = frozenset(chain.from_iterable(get_args(a) or (a,) for a in get_args(RunScenario)))
MANIP_STEPS = frozenset(get_args(ManipStep))


class NotFast(Exception):
    """A batch the fast reading does not take: it goes through the message models."""


def parse(datas: list[bytes]) -> list:
    try:
        return [from_json(d, allow_inf_nan=False) for d in datas]
    except ValueError:
        raise NotFast from None


def counts(values: list) -> list[int]:
    if values and not (set(map(type, values)) == {int} and min(values) >= 0 and max(values) <= INT64_MAX):
        raise NotFast
    return values


def floats(values: list) -> np.ndarray:
    """Finite JSON floats (an integer goes through the model, which takes it as a float)."""
    if values and set(map(type, values)) != {float}:
        raise NotFast
    out = np.array(values, dtype=np.float64)
    if not np.isfinite(out).all():  # 1e400 parses to inf
        raise NotFast
    return out


def name(value) -> str:
    if type(value) is not str or len(value) > MAX_NAME_LENGTH:
        raise NotFast
    return value


def names(value) -> tuple[str, ...]:
    if type(value) is not list or len(value) > MAX_JOINTS:
        raise NotFast
    return tuple(name(v) for v in value)


def commands(datas: list[bytes]):
    """(steps, stamps, seqs, joint-name tuples, scenarios, q lists, every q value in a row) of command
    messages."""
    ds = parse(datas)
    try:
        headers = [d["header"] for d in ds]
        seq, stamp = counts([h["seq"] for h in headers]), counts([h["stamp_ns"] for h in headers])
        step = counts([d["step"] for d in ds])
        name_lists, q, sc = [d["names"] for d in ds], [d["q"] for d in ds], [d["scenario"] for d in ds]
    except (KeyError, TypeError):
        raise NotFast from None
    if set(map(type, q)) != {list} or max(map(len, q)) > MAX_JOINTS:
        raise NotFast
    flat = floats(list(chain.from_iterable(q)))
    seen: dict[tuple, tuple[str, ...]] = {}
    joint_names = []
    for n in name_lists:  # most messages name the same joints: each new list is checked once
        if type(n) is not list:
            raise NotFast
        try:
            key = tuple(n)
            checked = seen.get(key)
        except TypeError:  # a list or an object among the names
            raise NotFast from None
        if checked is None:
            checked = seen[key] = names(n)
        joint_names.append(checked)
    if not all(type(s) is str for s in sc) or not set(sc) <= SCENARIOS:
        raise NotFast
    return step, stamp, seq, joint_names, sc, q, flat


def targets(datas: list[bytes]) -> tuple[list[int], list[int], np.ndarray]:
    """(steps, stamps, (n, 3) positions) of handle targets."""
    ds = parse(datas)
    try:
        stamp = counts([d["header"]["stamp_ns"] for d in ds])
        step = counts([d["step"] for d in ds])
        pos = [d["pose"]["position"] for d in ds]
        xyz = floats([v for p in pos for v in (p["x"], p["y"], p["z"])])
    except (KeyError, TypeError):
        raise NotFast from None
    return step, stamp, xyz


def diagnostics(datas: list[bytes], arm_index: dict[str, int], n_arms: int):
    """(steps, stamps, frame times, (n, A) m as logged, NaN where missing, (n, A) kept-step flags)."""
    ds = parse(datas)
    try:
        stamp = counts([d["header"]["stamp_ns"] for d in ds])
        step = counts([d["step"] for d in ds])
        frame_time = floats([d["frame_time_us"] for d in ds])
        arms = [d["arms"] for d in ds]
        if set(map(type, arms)) != {list} or max(map(len, arms)) > MAX_ARMS:
            raise NotFast
        m = np.full((len(ds), n_arms), np.nan)
        fired = np.zeros((len(ds), n_arms), dtype=np.int64)
        entries = list(chain.from_iterable(arms))
        m_all = floats([e["manipulability"] for e in entries])
        kinds = [e.get("manip_step", "none") for e in entries]
        if not set(kinds) <= MANIP_STEPS:
            raise NotFast
        if entries:
            arm_names = [e["arm"] for e in entries]
            if set(map(type, arm_names)) != {str} or max(map(len, arm_names)) > MAX_NAME_LENGTH:
                raise NotFast
            col = np.array([arm_index.get(a, -1) for a in arm_names])
            row = np.repeat(np.arange(len(ds)), [len(r) for r in arms])
            sel = np.flatnonzero(col >= 0)
            key = row[sel] * n_arms + col[sel]
            if len(np.unique(key)) != len(key):  # an arm named twice in a message: its last entry, as the models'
                raise NotFast
            m[row[sel], col[sel]] = m_all[sel]
            fired[row[sel], col[sel]] = np.array(kinds)[sel] != "none"
    except (KeyError, TypeError, AttributeError):
        raise NotFast from None
    return step, stamp, frame_time, m, fired
