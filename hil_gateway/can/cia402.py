"""CiA 402 device control and CiA 301 NMT / COB-IDs: the one definition of the protocol.

The gateway's master (``hil_gateway.service.cia402_master``) and the emulator's slaves
(``plant_emulator.cia402``) both take every state, bit, command value and identifier from here; the
DBC generator (``scripts/gen_dbc.py``) and the codec take the NMT tables and the COB-IDs. Standard library
only, no behaviour beyond decoding.

Sources: CiA 402 / IEC 61800-7-201 "device control" (power drive system state machine, statusword 0x6041
state coding, controlword 0x6040 device control commands); CiA 301 (NMT command specifiers, NMT states as
the heartbeat carries them, the predefined connection set of COB-IDs, emergency error codes).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

# --------------------------------------------------------------------------------------- CiA 402 states


class Cia402State(enum.StrEnum):
    """States of the CiA 402 power drive system state machine (the values appear in status JSON)."""

    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"
    UNKNOWN = "unknown"  # master side only: no statusword yet, or one that codes no state


# States in which a node is faulted (CiA 402: the fault reaction runs or has finished)
FAULT_STATES: frozenset[Cia402State] = frozenset({Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE})


class Statusword(enum.IntEnum):
    """Bit masks of the CiA 402 statusword (object 0x6041)."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # active low: 1 = quick stop NOT active
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11


# Statusword bits that code the state: bits 0-3, 5, 6 (some states leave bit 5 out: STATE_MASK_NO_QS)
STATE_MASK = 0x6F
STATE_MASK_NO_QS = 0x4F

_SW = Statusword
# CiA 402 table "statusword state coding": state -> (mask, value of statusword & mask), in decoding order
STATE_CODING: dict[Cia402State, tuple[int, int]] = {
    Cia402State.NOT_READY_TO_SWITCH_ON: (STATE_MASK_NO_QS, 0x00),
    Cia402State.SWITCH_ON_DISABLED: (STATE_MASK_NO_QS, _SW.SWITCH_ON_DISABLED),
    Cia402State.READY_TO_SWITCH_ON: (STATE_MASK, _SW.QUICK_STOP | _SW.READY_TO_SWITCH_ON),
    Cia402State.SWITCHED_ON: (STATE_MASK, _SW.QUICK_STOP | _SW.SWITCHED_ON | _SW.READY_TO_SWITCH_ON),
    Cia402State.OPERATION_ENABLED: (
        STATE_MASK,
        _SW.QUICK_STOP | _SW.OPERATION_ENABLED | _SW.SWITCHED_ON | _SW.READY_TO_SWITCH_ON,
    ),
    Cia402State.QUICK_STOP_ACTIVE: (
        STATE_MASK,
        _SW.OPERATION_ENABLED | _SW.SWITCHED_ON | _SW.READY_TO_SWITCH_ON,
    ),
    Cia402State.FAULT_REACTION_ACTIVE: (
        STATE_MASK_NO_QS,
        _SW.FAULT | _SW.OPERATION_ENABLED | _SW.SWITCHED_ON | _SW.READY_TO_SWITCH_ON,
    ),
    Cia402State.FAULT: (STATE_MASK_NO_QS, _SW.FAULT),
}

# The state bits (0-3, 5, 6) a slave reports in each state (0x00, 0x40, 0x21, 0x23, 0x27, 0x07, 0x0F, 0x08)
STATUSWORD_OF_STATE: dict[Cia402State, int] = {s: int(value) for s, (_mask, value) in STATE_CODING.items()}


def _decode_low_bits(low: int) -> Cia402State:
    for state, (mask, value) in STATE_CODING.items():
        if low & mask == value:
            return state
    return Cia402State.UNKNOWN


# state of every value of statusword bits 0-6 (the coding uses no higher bit)
_STATE_OF_LOW_BITS: tuple[Cia402State, ...] = tuple(_decode_low_bits(low) for low in range(0x80))


def state_from_statusword(statusword: int | None) -> Cia402State:
    """The CiA 402 state a statusword (0x6041) codes; UNKNOWN for None (none received) or no state."""
    if statusword is None:
        return Cia402State.UNKNOWN
    return _STATE_OF_LOW_BITS[int(statusword) & 0x7F]


# ---------------------------------------------------------------------------------- CiA 402 controlword


class ControlwordBit(enum.IntEnum):
    """Bit masks of the CiA 402 controlword (object 0x6040)."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # active low: 0 = quick stop requested
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7  # the rising edge resets a fault


class Controlword(enum.IntEnum):
    """Controlwords of the CiA 402 device control commands (the values a master sends)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007  # same word as SWITCH_ON (an alias); from OPERATION ENABLED: transition 5
    ENABLE_OPERATION = 0x000F  # "switch on + enable operation" from READY TO SWITCH ON (transitions 3 + 4)
    FAULT_RESET = 0x0080


def decode_controlword(controlword: int, previous_controlword: int = 0) -> Controlword | None:
    """The device control command a received controlword carries (CiA 402 "device control commands").

    Fault reset is the rising edge of bit 7 (so it needs the previous controlword); while bit 7 stays high
    there is no command (None), the other bits are ignored. Otherwise the first of: bit 1 low = disable
    voltage, bit 2 low = quick stop, bit 0 low = shutdown, bit 3 high = enable operation, else switch on.
    """
    if controlword & ControlwordBit.FAULT_RESET:
        return None if previous_controlword & ControlwordBit.FAULT_RESET else Controlword.FAULT_RESET
    if not controlword & ControlwordBit.ENABLE_VOLTAGE:
        return Controlword.DISABLE_VOLTAGE
    if not controlword & ControlwordBit.QUICK_STOP:
        return Controlword.QUICK_STOP
    if not controlword & ControlwordBit.SWITCH_ON:
        return Controlword.SHUTDOWN
    if controlword & ControlwordBit.ENABLE_OPERATION:
        return Controlword.ENABLE_OPERATION
    return Controlword.SWITCH_ON


# ------------------------------------------------------------------------------------------- CiA 301 NMT


class NmtCommand(enum.IntEnum):
    """CiA 301 NMT command specifiers (byte 0 of the NMT frame, COB-ID 0x000; byte 1: node id, 0 = all)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """CiA 301 NMT states; the value is the state byte of the heartbeat (0x00 only in the boot-up message)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# Names of the NMT commands and heartbeat states (DBC value tables, codec ``command_name`` / ``state_name``)
NMT_COMMAND_NAMES: dict[int, str] = {
    NmtCommand.START.value: "start",
    NmtCommand.STOP.value: "stop",
    NmtCommand.ENTER_PRE_OPERATIONAL.value: "pre_operational",
    NmtCommand.RESET_NODE.value: "reset_node",
    NmtCommand.RESET_COMMUNICATION.value: "reset_communication",
}
NMT_STATE_NAMES: dict[int, str] = {s.value: s.name.lower() for s in NmtState}


class EmcyCode(enum.IntEnum):
    """Emergency error codes (EMCY bytes 0-1) the code base sends (CiA 301 / CiA 402)."""

    NO_ERROR = 0x0000  # "error reset or no error": a fault was cleared
    CONTINUOUS_OVER_CURRENT = 0x2310  # CiA 402
    RPDO_TIMEOUT = 0x8250  # CiA 301: "RPDO timeout"


# EMCY error code names (DBC value table of ErrorCode): the CiA 301 generic and communication codes, the
# CiA 402 codes above. A real drive sends more specific codes of these classes (e.g. 0x2311 .. 0x231F).
EMCY_CODE_NAMES: dict[int, str] = {
    0x0000: "no_error",
    0x1000: "generic_error",
    0x2000: "current",
    0x2100: "current_device_input_side",
    0x2200: "current_inside_the_device",
    0x2300: "current_device_output_side",
    EmcyCode.CONTINUOUS_OVER_CURRENT.value: "continuous_over_current",
    0x3000: "voltage",
    0x3100: "mains_voltage",
    0x3200: "voltage_inside_the_device",
    0x3300: "output_voltage",
    0x4000: "temperature",
    0x4100: "ambient_temperature",
    0x4200: "device_temperature",
    0x5000: "device_hardware",
    0x6000: "device_software",
    0x6100: "internal_software",
    0x6200: "user_software",
    0x6300: "data_set",
    0x7000: "additional_modules",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "can_overrun",
    0x8120: "can_error_passive",
    0x8130: "life_guard_or_heartbeat_error",
    0x8140: "recovered_from_bus_off",
    0x8150: "can_id_collision",
    0x8200: "protocol_error",
    0x8210: "pdo_not_processed_length_error",
    0x8220: "pdo_length_exceeded",
    0x8240: "unexpected_sync_data_length",
    EmcyCode.RPDO_TIMEOUT.value: "rpdo_timeout",
    0x9000: "external_error",
    0xF000: "additional_functions",
    0xFF00: "device_specific",
}


# ------------------------------------------------------------------- statusword / controlword fields


@dataclass(frozen=True)
class WordField:
    """A named bit field of the statusword or controlword, for the DBC bit signals and their value tables.

    Attributes:
        name: signal name in the DBC (CamelCase, e.g. ``OperationEnabled``).
        bit: first bit in the word; length: bits.
        choices: value table (empty for multi-bit fields whose meaning depends on the mode).
        comment: what the field means (CiA 402).
    """

    name: str
    bit: int
    length: int = 1
    choices: dict[int, str] = field(default_factory=dict)
    comment: str = ""


def _flag(name: str, bit: int, off: str, on: str, comment: str) -> WordField:
    return WordField(name, bit, 1, {0: off, 1: on}, comment)


_S = Statusword
# Statusword 0x6041 (CiA 402 "statusword"): bits 0-3, 5, 6 code the state (STATE_CODING)
STATUSWORD_FIELDS: tuple[WordField, ...] = (
    _flag("ReadyToSwitchOn", _S.READY_TO_SWITCH_ON.bit_length() - 1, "no", "ready_to_switch_on", "state bit"),
    _flag("SwitchedOn", _S.SWITCHED_ON.bit_length() - 1, "no", "switched_on", "state bit"),
    _flag("OperationEnabled", _S.OPERATION_ENABLED.bit_length() - 1, "no", "operation_enabled", "state bit"),
    _flag("Fault", _S.FAULT.bit_length() - 1, "no_fault", "fault", "state bit: a fault is present"),
    _flag("VoltageEnabled", _S.VOLTAGE_ENABLED.bit_length() - 1, "no", "voltage_enabled", "high voltage on"),
    _flag(
        "QuickStop",
        _S.QUICK_STOP.bit_length() - 1,
        "quick_stop_active",
        "quick_stop_not_active",
        "state bit, active low",
    ),
    _flag(
        "SwitchOnDisabled", _S.SWITCH_ON_DISABLED.bit_length() - 1, "no", "switch_on_disabled", "state bit"
    ),
    _flag("Warning", _S.WARNING.bit_length() - 1, "no_warning", "warning", "a warning is present"),
    WordField("ManufacturerBit8", 8, 1, {}, "manufacturer specific"),
    _flag("Remote", _S.REMOTE.bit_length() - 1, "local", "remote", "1: the controlword is obeyed"),
    _flag("TargetReached", _S.TARGET_REACHED.bit_length() - 1, "no", "target_reached", "mode specific"),
    _flag(
        "InternalLimitActive", _S.INTERNAL_LIMIT.bit_length() - 1, "no", "internal_limit_active", "a limit"
    ),
    WordField(
        "OperationModeSpecific", 12, 2, {}, "bits 12-13, mode specific (CSP/CST: bit 12 follows command)"
    ),
    WordField("ManufacturerBits14_15", 14, 2, {}, "manufacturer specific"),
)

_C = ControlwordBit
# Controlword 0x6040 (CiA 402 "controlword"): bits 0-3 and 7 give the device control command
CONTROLWORD_FIELDS: tuple[WordField, ...] = (
    _flag("SwitchOn", _C.SWITCH_ON.bit_length() - 1, "no", "switch_on", "command bit"),
    _flag("EnableVoltage", _C.ENABLE_VOLTAGE.bit_length() - 1, "no", "enable_voltage", "command bit"),
    _flag(
        "QuickStop", _C.QUICK_STOP.bit_length() - 1, "quick_stop", "no_quick_stop", "command bit, active low"
    ),
    _flag("EnableOperation", _C.ENABLE_OPERATION.bit_length() - 1, "no", "enable_operation", "command bit"),
    WordField("OperationModeSpecific", 4, 3, {}, "bits 4-6, mode specific"),
    _flag("FaultReset", _C.FAULT_RESET.bit_length() - 1, "no", "fault_reset", "rising edge resets a fault"),
    _flag("Halt", 8, "no", "halt", "stop the motion (mode specific)"),
    WordField("OperationModeSpecific9", 9, 1, {}, "mode specific"),
    WordField("Reserved10", 10, 1, {}, "reserved"),
    WordField("ManufacturerBits11_15", 11, 5, {}, "manufacturer specific"),
)


# ------------------------------------------------------------------------------------- CiA 301 COB-IDs

NODE_ID_MIN = 1
NODE_ID_MAX = 127

# Function codes of the CiA 301 predefined connection set (COB-ID = function code + node id)
COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY = 0x080
COB_TPDO = (0x180, 0x280, 0x380, 0x480)  # TPDO1..4 (node -> master)
COB_RPDO = (0x200, 0x300, 0x400, 0x500)  # RPDO1..4 (master -> node)
COB_SDO_TX = 0x580  # SDO server -> client (the node's answers)
COB_SDO_RX = 0x600  # SDO client -> server (requests to the node)
COB_HEARTBEAT = 0x700


def _node(node: int) -> int:
    if not NODE_ID_MIN <= node <= NODE_ID_MAX:
        raise ValueError(f"CANopen node id {node!r} outside {NODE_ID_MIN}..{NODE_ID_MAX}")
    return node


def emcy_id(node: int) -> int:
    """COB-ID of ``node``'s EMCY: 0x080 + node."""
    return COB_EMCY + _node(node)


def tpdo_id(node: int, pdo: int = 1) -> int:
    """COB-ID of ``node``'s TPDO ``pdo`` (1..4): 0x180 / 0x280 / 0x380 / 0x480 + node."""
    if not 1 <= pdo <= 4:
        raise ValueError(f"TPDO number {pdo!r} outside 1..4")
    return COB_TPDO[pdo - 1] + _node(node)


def rpdo_id(node: int, pdo: int = 1) -> int:
    """COB-ID of ``node``'s RPDO ``pdo`` (1..4): 0x200 / 0x300 / 0x400 / 0x500 + node."""
    if not 1 <= pdo <= 4:
        raise ValueError(f"RPDO number {pdo!r} outside 1..4")
    return COB_RPDO[pdo - 1] + _node(node)


def sdo_tx_id(node: int) -> int:
    """COB-ID of ``node``'s SDO responses (server -> client): 0x580 + node."""
    return COB_SDO_TX + _node(node)


def sdo_rx_id(node: int) -> int:
    """COB-ID of SDO requests to ``node`` (client -> server): 0x600 + node."""
    return COB_SDO_RX + _node(node)


def heartbeat_id(node: int) -> int:
    """COB-ID of ``node``'s heartbeat and boot-up message: 0x700 + node."""
    return COB_HEARTBEAT + _node(node)


# ------------------------------------------------------------------ CiA 402 objects and modes of operation


class ModeOfOperation(enum.IntEnum):
    """CiA 402 modes of operation (objects 0x6060 / 0x6061, INTEGER8)."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


def supported_modes_bits(*modes: ModeOfOperation) -> int:
    """The value of 0x6502 "supported drive modes" for ``modes`` (bit ``mode - 1`` per mode)."""
    return sum(1 << (int(m) - 1) for m in set(modes))


def modes_in_bits(bits: int) -> frozenset[int]:
    """The modes a 0x6502 value lists."""
    return frozenset(int(m) for m in ModeOfOperation if m > 0 and bits >> (int(m) - 1) & 1)


class OdIndex(enum.IntEnum):
    """Object dictionary indices (CiA 301 communication area, CiA 402 profile area) the code base uses."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    DEVICE_NAME = 0x1008
    PRODUCER_HEARTBEAT_TIME = 0x1017
    IDENTITY = 0x1018
    RPDO1_COMMUNICATION = 0x1400
    RPDO1_MAPPING = 0x1600
    TPDO1_COMMUNICATION = 0x1800
    TPDO1_MAPPING = 0x1A00
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    MODES_OF_OPERATION = 0x6060
    MODES_OF_OPERATION_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    VELOCITY_ACTUAL = 0x606C
    TARGET_TORQUE = 0x6071
    MOTOR_RATED_TORQUE = 0x6076
    TORQUE_ACTUAL = 0x6077
    TARGET_POSITION = 0x607A
    SUPPORTED_DRIVE_MODES = 0x6502


def pdo_map_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (CiA 301: index << 16 | sub-index << 8 | length in bits)."""
    return (index & 0xFFFF) << 16 | (subindex & 0xFF) << 8 | (bits & 0xFF)


# COB-ID bit 31 of a PDO communication parameter (sub 1): 1 = PDO not valid (disabled)
PDO_COB_ID_INVALID = 1 << 31
