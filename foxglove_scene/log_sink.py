"""The Foxglove channels into a project log: a :class:`FoxgloveStream` writing through a LogWriter's extra
channels (``extra_channel`` / ``write_extra``), beside the registry's channels and without touching them."""

from __future__ import annotations

from pydantic import BaseModel

from kinematics.cell_model import CellModel

from .channels import CHANNELS, schemas_version
from .stream import FoxgloveStream, Out

METADATA_NAME = "foxglove"


class FoxgloveLog:
    def __init__(self, writer, cell: CellModel, urdf_texts: dict[str, str] | None = None, start_ns: int = 0):
        """``writer``: an open LogWriter; ``start_ns``: the run's start, the stamp and log time of the scene."""
        self.writer = writer
        self.stream = FoxgloveStream(cell, urdf_texts)
        self._last_time = start_ns
        for ch in CHANNELS:
            writer.extra_channel(ch.topic, ch.schema_name, ch.schema, {"schemas": schemas_version()})
        self._write(self.stream.start(start_ns, start_ns))

    def wants(self, topic_name: str) -> bool:
        """Whether :meth:`feed` would write anything for a message of this topic (FoxgloveStream.wants)."""
        return self.stream.wants(topic_name)

    def feed(self, topic_name: str, arm: str | None, msg: BaseModel, log_time_ns: int) -> None:
        self._last_time = log_time_ns
        self._write(self.stream.feed(topic_name, arm, msg, log_time_ns))

    def feed_step(self, step, stamp_ns, payload, targets, qs, log_time_ns: int) -> None:
        """A whole planner step at once (FoxgloveStream.feed_step)."""
        self._last_time = log_time_ns
        self._write(self.stream.feed_step(step, stamp_ns, payload, targets, qs, log_time_ns))

    def step_messages(self, step, stamp_ns, payload, targets, qs, log_time_ns: int) -> list[tuple[str, bytes]]:
        """:meth:`feed_step`'s messages as ``(topic, data)``, for the caller to write at ``log_time_ns`` with the
        step's other messages (LogWriter.write_many)."""
        self._last_time = log_time_ns
        return [(t, d) for t, d, _ in self.stream.feed_step(step, stamp_ns, payload, targets, qs, log_time_ns)]

    def steps_messages(self, steps, stamps_ns, payloads, targets, qs, log_times_ns) -> list[list[tuple[str, bytes]]]:
        """:meth:`step_messages` of n steps in a row (FoxgloveStream.feed_steps), one list per step."""
        if len(log_times_ns):
            self._last_time = log_times_ns[-1]
        out = self.stream.feed_steps(steps, stamps_ns, payloads, targets, qs, log_times_ns)
        return [[(t, d) for t, d, _ in step] for step in out]

    def finish(self) -> None:
        """Writes the last step and a ``foxglove`` metadata record: what was written, skipped, not drawn."""
        self._write(self.stream.finish(self._last_time))
        s = self.stream
        self.writer.add_metadata(
            METADATA_NAME,
            {
                "schemas": schemas_version(),
                "robot_steps": str(s.steps),
                "frames": str(len(s.frames.moving) + len(s.static_frames)),
                "skipped": ", ".join(f"{k}: {n}" for k, n in sorted(s.skipped.items())),
                "notes": "; ".join(s.notes),
            },
        )

    def _write(self, out: Out) -> None:
        for topic, data, log_time in out:
            self.writer.write_extra(topic, data, log_time)
