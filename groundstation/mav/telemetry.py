"""Asking an aircraft for its position often enough, and measuring what it really sends. Sans-IO.

ArduPlane streams GLOBAL_POSITION_INT at 1 Hz per port by default (SRn_POSITION, in
GCS_MAVLink_Parameters.cpp); at 22 m/s that is 22 m between fixes, more than the 12 m the
original rules call a collision. So the service asks each aircraft for ``want_hz``:

1. COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL(GLOBAL_POSITION_INT, 1e6 / want_hz us), which
   GCS_MAVLINK::set_message_interval answers ACCEPTED (DENIED for a message it has no
   ap_message for, or when param3, the response target, is non-zero); PX4 honours it too;
2. if that is refused or never answered, REQUEST_DATA_STREAM(MAV_DATA_STREAM_POSITION,
   want_hz, start): GCS_MAVLINK::handle_request_data_stream sets STREAM_POSITION's rate, which
   carries MSG_LOCATION; it sends no acknowledgement, so only the measured rate tells.

:class:`RateMeter` measures the rate the aircraft delivers, from the boot-time stamps of its
fixes (link jitter does not enter). When the measured rate stays under ``accept`` of the
wanted one, the request is made again (an aircraft that rebooted forgot it); the state says
which way was last tried.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.channel import Answer, CommandChannel, Kind, PendingCommand


class RateMeter:
    """Messages per second over the last ``window`` s of the sender's own clock."""

    def __init__(self, window: float = 5.0):
        self.window = float(window)
        self.stamps: deque[float] = deque()

    def add(self, boot_s: float) -> None:
        if self.stamps and boot_s < self.stamps[-1] - 1.0:
            self.stamps.clear()              # the sender rebooted: its clock went back
        self.stamps.append(boot_s)
        while self.stamps and self.stamps[0] < boot_s - self.window:
            self.stamps.popleft()

    @property
    def hz(self) -> float | None:
        if len(self.stamps) < 3:
            return None
        span = self.stamps[-1] - self.stamps[0]
        return (len(self.stamps) - 1) / span if span > 0 else None


class Ask(enum.Enum):
    IDLE = "idle"
    INTERVAL = "set-message-interval"        # waiting for its COMMAND_ACK
    DATA_STREAM = "request-data-stream"      # sent; judged by the measured rate
    GRANTED = "granted"


@dataclass(frozen=True)
class TelemetryPolicy:
    want_hz: float = 4.0
    accept: float = 0.7           # a measured rate this fraction of the wanted one will do
    recheck_s: float = 10.0       # how often the measured rate is judged


class TelemetryRequest:
    """One aircraft's position stream: ask, measure, ask again."""

    def __init__(self, channel: CommandChannel, policy: TelemetryPolicy = TelemetryPolicy()):
        self.channel = channel
        self.policy = policy
        self.state = Ask.IDLE
        self.meter = RateMeter()
        self.requests = 0
        self.refusals: list[str] = []
        self._judged_at = -math.inf

    @property
    def measured_hz(self) -> float | None:
        return self.meter.hz

    def start(self, now: float) -> list:
        """Ask by SET_MESSAGE_INTERVAL (the first time, and whenever the rate falls short)."""
        if self.policy.want_hz <= 0:
            return []
        self.state = Ask.INTERVAL
        self.requests += 1
        self._judged_at = now
        ts, tc = self.channel.target_system, self.channel.target_component
        interval_us = 1e6 / self.policy.want_hz
        cmd = PendingCommand(
            Kind.INTERVAL, "SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT",
            lambda a: mavlink.MAVLink_command_long_message(
                ts, tc, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, min(a - 1, 255),
                float(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0),
            ack_command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        return self.channel.issue(cmd, now)

    def on_position(self, boot_s: float) -> None:
        self.meter.add(boot_s)

    def on_command_ack(self, msg, now: float) -> list:
        answer = self.channel.on_command_ack(msg, now)
        return [] if answer is None else self._answered(answer, now)

    def poll(self, now: float) -> list:
        out, answers = self.channel.poll(now)
        for a in answers:
            out += self._answered(a, now)
        if self.state in (Ask.GRANTED, Ask.DATA_STREAM) and now - self._judged_at >= self.policy.recheck_s:
            self._judged_at = now
            hz = self.meter.hz
            if hz is None or hz < self.policy.accept * self.policy.want_hz:
                out += self.start(now) if self.state is Ask.GRANTED else self._data_stream(now)
        return out

    def _answered(self, a: Answer, now: float) -> list:
        if a.cmd.kind is not Kind.INTERVAL or self.state is not Ask.INTERVAL:
            return []
        if a.ok:
            self.state = Ask.GRANTED
            return []
        self.refusals.append(a.result)
        return self._data_stream(now)

    def _data_stream(self, now: float) -> list:
        self.state = Ask.DATA_STREAM
        self.requests += 1
        self._judged_at = now
        ts, tc = self.channel.target_system, self.channel.target_component
        return [mavlink.MAVLink_request_data_stream_message(
            ts, tc, mavlink.MAV_DATA_STREAM_POSITION, int(round(self.policy.want_hz)), 1)]

    def summary(self) -> dict:
        hz = self.meter.hz
        return {"want_hz": self.policy.want_hz, "measured_hz": None if hz is None else round(hz, 2),
                "state": self.state.value, "requests": self.requests, "refusals": list(self.refusals)}
