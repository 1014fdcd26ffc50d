"""The MAVLink face's parameter protocol: PARAM_REQUEST_LIST / _READ, PARAM_SET.

Every parameter is a REAL32; a set is echoed to every link as PARAM_VALUE with
the value now in force (the protocol's way of saying "refused" is to echo the
unchanged value).
"""

from __future__ import annotations

from typing import Any

from sitl_sim.mavlink.core import ML, STATUSTEXT_CHUNK_LEN
from sitl_sim.mavlink.telemetry import ESC_RATE_PARAM, _Telemetry

__all__: list[str] = []


class _Params(_Telemetry):
    """The parameter protocol (the layer above :class:`sitl_sim.mavlink.telemetry._Telemetry`)."""

    def _param_value(self, name: str, index: int) -> Any:
        return ML.MAVLink_param_value_message(
            name.encode("ascii"),
            float(self._vehicle.get_param(name)),
            ML.MAV_PARAM_TYPE_REAL32,
            len(self._param_names),
            index,
        )

    def _on_param_request_list(self, link: int, msg: Any) -> None:
        for index, name in enumerate(self._param_names):
            self._send(link, self._param_value(name, index))

    def _on_param_request_read(self, link: int, msg: Any) -> None:
        index = int(msg.param_index)
        if index >= 0:
            if index >= len(self._param_names):
                return
            name = self._param_names[index]
        else:
            name = _param_id(msg.param_id)
            if name not in self._param_names:
                return
            index = self._param_names.index(name)
        self._send(link, self._param_value(name, index))

    def _on_param_set(self, link: int, msg: Any) -> None:
        name = _param_id(msg.param_id)
        if name not in self._param_names:
            self.send_statustext(ML.MAV_SEVERITY_WARNING, f"unknown parameter {name[:30]}")
            return
        try:
            self._vehicle.set_param(name, float(msg.param_value))
        except (ValueError, KeyError) as exc:
            self.send_statustext(
                ML.MAV_SEVERITY_WARNING, f"{name}: {exc}"[: STATUSTEXT_CHUNK_LEN * 2]
            )
        else:
            self._on_param_changed(name)
        # Success or not, everyone learns the value now in force (the protocol's
        # way of saying "refused" is to echo the unchanged value).
        value_msg = self._param_value(name, self._param_names.index(name))
        self._broadcast(value_msg)

    def _on_param_changed(self, name: str) -> None:
        """A parameter was set (hook; personalities extend it)."""
        if name == ESC_RATE_PARAM:
            self._configure_esc_rate()


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).strip("\x00")
