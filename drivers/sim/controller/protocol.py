"""UR's RTDE wire protocol (version 2) as the loopback controller speaks it: message types, the
field types of every documented input and output variable (UR's RTDE guide), and packing.

A message is ``>HB`` (size including the 3-byte header, type) followed by its body."""

from __future__ import annotations

import struct

RTDE_PORT = 30004  # ur_rtde always uses this port
DASHBOARD_PORT = 29999

# Message types (the header is ``>HB``: size including the header, type).
REQUEST_PROTOCOL_VERSION = 86  # 'V'
GET_URCONTROL_VERSION = 118  # 'v'
TEXT_MESSAGE = 77  # 'M'
DATA_PACKAGE = 85  # 'U'
CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
CONTROL_PACKAGE_SETUP_INPUTS = 73  # 'I'
CONTROL_PACKAGE_START = 83  # 'S'
CONTROL_PACKAGE_PAUSE = 80  # 'P'

TYPE_FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

# RTDE output variables and their documented types (UR's RTDE guide, "Controller outputs").
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_current_window": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "time_scale_source": "UINT32",
}


def _add_registers(types: dict[str, str], *directions: str) -> None:
    """The general-purpose registers: int and double 0-47, bits 64-127, per direction."""
    for direction in directions:
        for i in range(48):
            types[f"{direction}_int_register_{i}"] = "INT32"
            types[f"{direction}_double_register_{i}"] = "DOUBLE"
        for i in range(64, 128):
            types[f"{direction}_bit_register_{i}"] = "BOOL"


_add_registers(OUTPUT_TYPES, "output", "input")  # a client may read back the input registers

# RTDE input variables (the client writes them) and their documented types.
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
_add_registers(INPUT_TYPES, "input")



def neutral_value(type_name: str):
    fmt = TYPE_FORMATS[type_name]
    n = int(fmt[:-1]) if len(fmt) > 1 else 1
    zero = 0.0 if fmt[-1] == "d" else (False if fmt[-1] == "?" else 0)
    return [zero] * n if n > 1 else zero


def pack_value(type_name: str, value) -> bytes:
    """One field in its RTDE wire format (big-endian)."""
    fmt = TYPE_FORMATS[type_name]
    if len(fmt) > 1:
        values = [float(v) if fmt[-1] == "d" else int(v) for v in value]
        if len(values) != int(fmt[:-1]):
            raise ValueError(f"{type_name} needs {fmt[:-1]} values, got {len(values)}")
        return struct.pack(">" + fmt, *values)
    if fmt == "d":
        return struct.pack(">d", float(value))
    if fmt == "?":
        return struct.pack(">?", bool(value))
    return struct.pack(">" + fmt, int(value))


def pack_fields(types, values, recipe_id: int = 1) -> bytes:
    """A data package (header, recipe id, fields) packed field by field with :func:`pack_value`,
    a field whose value is None as its neutral value: the reference :class:`OutputRecipe` matches."""
    fields = b"".join(pack_value(t, neutral_value(t) if v is None else v) for t, v in zip(types, values))
    return message(DATA_PACKAGE, struct.pack(">B", recipe_id) + fields)


class OutputRecipe:
    """An accepted output recipe's data package in one precompiled :class:`struct.Struct` (header,
    recipe id and every field, vectors flattened): :meth:`pack` gives the bytes :func:`pack_fields`
    does, in a seventh of its time (9 against 65 us for ur_rtde's default 58 fields, which a 5.x
    controller's two clients ask for at 500 Hz)."""

    def __init__(self, names, types, recipe_id: int = 1):
        self.names, self.types, self.recipe_id = tuple(names), tuple(types), recipe_id
        formats = [TYPE_FORMATS[t] for t in self.types]
        self._struct = struct.Struct(">HBB" + "".join(formats))
        self._head = (self._struct.size, DATA_PACKAGE, recipe_id)
        # (name, vector length or 0 for a scalar, neutral value)
        self._fields = tuple((n, int(f[:-1]) if len(f) > 1 else 0, neutral_value(t))
                             for n, t, f in zip(self.names, self.types, formats))

    def pack(self, values: dict) -> bytes:
        """The data package carrying ``values`` (name -> value; a missing name: its neutral value)."""
        flat = list(self._head)
        add, extend, get = flat.append, flat.extend, values.get
        try:
            for name, n, neutral in self._fields:
                v = get(name)
                if v is None:
                    v = neutral
                if n:
                    if len(v) != n:
                        raise ValueError
                    extend(v)
                else:
                    add(v)
            return self._struct.pack(*flat)
        except (struct.error, TypeError, ValueError):
            # a value struct takes only after a conversion (a float for an integer field) or not at
            # all: the reference packing converts it, or raises its own error
            return pack_fields(self.types, [get(name) for name in self.names], self.recipe_id)


def unpack_fields(types: list[str], payload: bytes) -> list:
    """Decode a data package body (after the recipe id) field by field."""
    out, offset = [], 0
    for t in types:
        fmt = ">" + TYPE_FORMATS[t]
        size = struct.calcsize(fmt)
        vals = struct.unpack_from(fmt, payload, offset)
        offset += size
        out.append(list(vals) if len(vals) > 1 else vals[0])
    return out


def message(msg_type: int, body: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(body), msg_type) + body

