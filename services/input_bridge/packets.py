"""The bridge without I/O: datagram bytes in, a checked controller sample and payload pose (cell frame) out.

Every datagram either becomes an :class:`Accepted`, is a session request answered by :meth:`BridgeCore.session_reply`,
or is counted under one drop reason; neither method raises, whatever the bytes. With pairing, a packet must carry
a valid auth tag under the run's session key unless it came over a channel that was paired already (a WebSocket
whose client proved the code): ``handle(data, paired=True)``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Hashable
from dataclasses import dataclass

from schemas.geometry import Pose

from .config import BridgeConfig
from .filters import FILTER_REASONS, PacketFilter
from .frames import xr_to_cell
from .grab import Clutch
from .limits import TokenBucket
from .pairing import Pairing
from .protocol import AUTH_REASONS, REASONS, ControllerPacket, PacketError, decode_packet, tag_is_valid
from .session import SessionError, decode_request, encode_reply
from .transform import Transform

log = logging.getLogger(__name__)

# Session requests that get no answer: not tagged with the pairing key (or pairing is off), or over the budget.
SESSION_REASONS = ("bad_hello", "hello_limited")
# "internal" counts a bug in this code that a packet triggered; it should stay at zero.
DROP_REASONS = REASONS + AUTH_REASONS + FILTER_REASONS + SESSION_REASONS + ("internal",)
# Session replies are as long as the requests; this bounds how much the bridge sends to anyone with the code.
SESSION_REPLIES_PER_S = 20.0


@dataclass(frozen=True)
class Accepted:
    packet: ControllerPacket
    controller: Pose  # cell frame, cell axes
    payload: Pose | None  # where the payload should be, while the grab hand holds it; else None
    event: str | None  # "grab" / "release" on the sample that changed the clutch


class BridgeCore:
    def __init__(self, config: BridgeConfig, pairing: Pairing | None = None):
        self.config = config
        self.pairing = pairing
        self.filter = PacketFilter(
            stale_window_ns=int(config.stale_window_ms * 1e6),
            max_lead_ns=int(config.max_lead_ms * 1e6),
            takeover_ns=int(config.takeover_ms * 1e6),
        )
        self.clutch = Clutch(
            Transform.from_pose(config.home),
            config.workspace,
            grab_above=config.grab_above,
            release_below=config.release_below,
        )
        self.accepted = 0
        self.dropped = {reason: 0 for reason in DROP_REASONS}
        self.sessions_answered = 0
        self._replies = TokenBucket(SESSION_REPLIES_PER_S, int(SESSION_REPLIES_PER_S))
        self._last_quat: dict[str, object] = {}
        self._operator = config.operator.transform()  # the XR origin in the cell frame, once

    @property
    def grabbed(self) -> bool:
        return self.clutch.grabbed

    @property
    def sender_restarts(self) -> int:
        return self.filter.restarts

    @property
    def payload(self) -> Pose:
        return self.clutch.payload.to_pose(self._last_quat.get("payload"))

    def handle(
        self, data: bytes | memoryview, paired: bool = False, source: Hashable = None, now_ns: int | None = None
    ) -> Accepted | None:
        """One datagram (or WebSocket message) from ``source``: a UDP address, a connection; ``now_ns``: the
        bridge's Unix time, read here when not given."""
        try:
            packet = decode_packet(data)
        except PacketError as exc:
            self.dropped[exc.reason] += 1
            return None
        if self.pairing is not None and not paired:
            # after decoding, so garbage costs no HMAC; before the filters, so a forgery cannot advance a stream
            if packet.auth_tag is None:
                self.dropped["unauthenticated"] += 1
                return None
            if not tag_is_valid(data, self.pairing.session_key):
                self.dropped["bad_tag"] += 1
                return None
        try:
            reason = self.filter.check(packet, source, now_ns)
            if reason is not None:
                self.dropped[reason] += 1
                return None
            return self._accept(packet)
        except Exception:
            self.dropped["internal"] += 1
            if self.dropped["internal"] == 1 or self.dropped["internal"] % 1000 == 0:
                log.exception("bridge: packet seq %d raised (%d so far)", packet.seq, self.dropped["internal"])
            return None

    def session_reply(self, data: bytes | memoryview, now_ns: int | None = None) -> bytes | None:
        """The answer to a session request (session.py): this run's salt, or None (counted) for anything else."""
        if self.pairing is None:
            self.dropped["bad_hello"] += 1
            return None
        try:
            nonce = decode_request(data, self.pairing.key)
        except SessionError:
            self.dropped["bad_hello"] += 1
            return None
        if not self._replies.take():
            self.dropped["hello_limited"] += 1
            return None
        self.sessions_answered += 1
        return encode_reply(nonce, self.pairing.salt, time.time_ns() if now_ns is None else now_ns, self.pairing.key)

    def release(self, source: Hashable) -> None:
        """``source``'s connection closed: another may drive its hands at once."""
        self.filter.release(source)

    def _accept(self, packet: ControllerPacket) -> Accepted:
        ctrl = xr_to_cell(Transform.from_xyz_quat(packet.position, packet.orientation), self._operator)
        controller = ctrl.to_pose(self._last_quat.get(packet.hand))
        self._last_quat[packet.hand] = controller.orientation.as_list()
        payload, event = None, None
        if packet.hand == self.config.grab_hand:
            update = self.clutch.update(ctrl, packet.grip, packet.tracked)
            event = update.event
            if update.grabbed:
                payload = update.payload.to_pose(self._last_quat.get("payload"))
                self._last_quat["payload"] = payload.orientation.as_list()
        self.accepted += 1
        return Accepted(packet, controller, payload, event)
