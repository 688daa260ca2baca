"""The fake autopilot's parameter protocol: PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET.

The table holds the airframe's parameters under the personality's names, and the fence's
(FENCE_*); GCS_Param's replies as ArduPilot sends them. ``ParametersMixin`` is part of
:class:`simlink.fake.autopilot.Autopilot`.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink




class ParametersMixin:
    """Parameters (a part of Autopilot)."""

    def _default_params(self) -> dict:
        """The airframe's parameters (ArduPlane's names) under this autopilot's names, in order."""
        names = self.personality.param_names
        return {names[n]: float(v) for n, v in self.flight.params.items() if n in names}

    def _param_value(self, name: str):
        index = list(self.params).index(name)
        return mavlink.MAVLink_param_value_message(name.encode(), float(self.params[name]),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index)

    def _on_param_request_read(self, msg, now):
        # GCS_MAVLINK::param_io_timer: by index, or by name when param_index is -1; an unknown
        # one is answered with PARAM_ERROR(MAV_PARAM_ERROR_DOES_NOT_EXIST) (send_param_error)
        names = list(self.params)
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else None
        else:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            name = name.rstrip("\x00")
        if name in self.params:
            return [self._param_value(name)]
        if not self.personality.param_error_replies:
            return []
        return [mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                    (name or "").encode()[:16], msg.param_index,
                                                    mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)]

    def _on_param_request_list(self, msg, now):
        return [self._param_value(n) for n in self.params]

    def _on_param_set(self, msg, now):
        # handle_param_set: an unknown name is refused (PARAM_ERROR); a set one is echoed
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name not in self.params or not math.isfinite(msg.param_value):
            return [] if not self.personality.param_error_replies else [
                mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(), name.encode()[:16],
                                                    -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)]
        self.params[name] = float(msg.param_value)
        # the airframe flies by it from the next sub-step on (the easystar's kinematics do not
        # depend on its parameters)
        own = {mine: theirs for theirs, mine in self.personality.param_names.items()}
        if name in own:
            self.flight.params[own[name]] = self.params[name]
        return [self._param_value(name)]
