"""One log read once and measured as it streams by, in memory bounded by the cell, not the log's length.

The cell is rebuilt from the log's head (a LogWriter writes its metadata and URDFs before any message), the
messages go through :class:`~analysis.frame_stream.FrameStream` into frames and through
:class:`~analysis.run_accumulator.RunAccumulator` into the run's statistics. A log whose head holds no cell
(not written by this project's LogWriter) is read into memory and measured as before.
"""

from __future__ import annotations

import json
from pathlib import Path

from services.runtime.mcap_log import LogData, read_log_head

from .frame_stream import FLUSH_MESSAGES, HORIZON_STEPS, FrameStream, SinkFailed
from .quantiles import SAMPLE_CAP
from .run_accumulator import SERIES_CAP, RunAccumulator
from .runs import PLANNER_TOPICS, RunResult, analyze, cell_of, check_frames, finish_run
from .segments import read_run, stream_run


def analyze_streamed(
    path: str | Path,
    sample_cap: int = SAMPLE_CAP,
    series_cap: int = SERIES_CAP,
    flush_messages: int = FLUSH_MESSAGES,
    horizon: int = HORIZON_STEPS,
) -> tuple[RunResult, LogData, list[str]]:
    """The run, its log's metadata and counts (no messages) and the notes on its segments."""
    path = str(path)
    meta, urdf_texts = read_log_head(path)
    try:
        cell_meta = json.loads(meta["cell"]["json"])
    except (KeyError, TypeError, json.JSONDecodeError):
        data, notes = read_run(path, PLANNER_TOPICS)  # raises the reader's own error for a log that is none
        return analyze(data, path), data, notes
    cell = cell_of(cell_meta, urdf_texts, path)
    acc = RunAccumulator(cell, path, sample_cap, series_cap)

    def add(block) -> None:
        try:
            acc.add(block)
        except Exception as e:
            raise SinkFailed(e) from e

    stream = FrameStream([a.name for a in cell.arms], add, flush_messages, horizon)
    try:
        data, notes = stream_run(path, PLANNER_TOPICS, batch_sink=stream.batches)
        stream.finish()
    except SinkFailed as e:
        raise e.args[0] from None
    check_frames(stream.frames, stream.ragged, path)
    late = []
    if stream.late:
        late.append(
            f"{stream.late} message(s) came more than {horizon} steps after their step's others and were left out"
        )
    run = finish_run(
        data.run_meta,
        cell,
        path,
        metrics=acc.metrics(),
        series=acc.series(),
        frames=stream.frames,
        per_arm=acc.per_arm(),
        max_abs_m_vs_logged=acc.max_abs_m_vs_logged(),
        median_dt=acc.median_dt(),
        first_scenario=acc.first_scenario or "",
        scenarios=acc.scenarios,
        planner_starts=len(stream.starts),
        incomplete=stream.incomplete,
        approximate=acc.approximate(),
        notes=late,
    )
    return run, data, notes
