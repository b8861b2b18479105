"""CiA 402 drive state machine as tables of enums (pure; used by the host and the simulator).

The host uses :data:`ENABLE_PATH` (state -> controlword that moves one step towards Operation
Enabled); the simulator uses :data:`TRANSITIONS` ((state, command) -> next state).
"""
from __future__ import annotations

from enum import Enum, IntEnum


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"
    UNKNOWN = "unknown"


# (mask, value, state) from CiA 402 table "statusword state coding", checked in this order.
STATUS_TABLE: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

# Statusword bits
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # 0 = quick stop active
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_OMS12 = 1 << 12  # CSP: drive follows target; IP: interpolation active; HM: homing attained
SW_OMS13 = 1 << 13  # CSP: following error; HM: homing error

# Bits of the state code used when building a statusword (simulator side).
STATE_CODE = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21 | SW_VOLTAGE_ENABLED,
    State.SWITCHED_ON: 0x23 | SW_VOLTAGE_ENABLED,
    State.OPERATION_ENABLED: 0x27 | SW_VOLTAGE_ENABLED,
    State.QUICK_STOP_ACTIVE: 0x07 | SW_VOLTAGE_ENABLED,
    State.FAULT_REACTION_ACTIVE: 0x0F | SW_VOLTAGE_ENABLED,
    State.FAULT: 0x08,
}


def decode_statusword(statusword: int) -> State:
    for mask, value, state in STATUS_TABLE:
        if statusword & mask == value:
            return state
    return State.UNKNOWN


class Controlword(IntEnum):
    """Controlword values the host sends (bits 0-3, 7; bit 4 is added in IP mode)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also "disable operation"
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


CW_FAULT_RESET_BIT = 1 << 7
CW_OMS4 = 1 << 4  # IP: enable interpolation; HM: homing operation start
CW_HALT = 1 << 8


class Command(Enum):
    DISABLE_VOLTAGE = "disable_voltage"
    QUICK_STOP = "quick_stop"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch_on"  # == disable operation
    ENABLE_OPERATION = "enable_operation"
    FAULT_RESET = "fault_reset"


def decode_controlword(controlword: int, previous: int = 0) -> Command:
    """Device-side command from a controlword (CiA 402 command coding); a fault reset is only
    the rising edge of bit 7 relative to ``previous``."""
    if controlword & CW_FAULT_RESET_BIT and not previous & CW_FAULT_RESET_BIT:
        return Command.FAULT_RESET
    if not controlword & 0x02:
        return Command.DISABLE_VOLTAGE
    if not controlword & 0x04:
        return Command.QUICK_STOP
    if not controlword & 0x01:
        return Command.SHUTDOWN
    if not controlword & 0x08:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


S = State
C = Command
# (state, command) -> next state; pairs not listed leave the state unchanged. Numbers = CiA 402.
TRANSITIONS: dict[tuple[State, Command], State] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 3 + 4
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 7
    (S.SWITCHED_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 4
    (S.SWITCHED_ON, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 6
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 10
    (S.OPERATION_ENABLED, C.SWITCH_ON): S.SWITCHED_ON,  # 5
    (S.OPERATION_ENABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 9
    (S.OPERATION_ENABLED, C.QUICK_STOP): S.QUICK_STOP_ACTIVE,  # 11
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 12
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 16 (option codes 5-8)
    (S.FAULT, C.FAULT_RESET): S.SWITCH_ON_DISABLED,  # 15
}

# Host side: the controlword that moves one step from a state towards Operation Enabled.
ENABLE_PATH: dict[State, Controlword | None] = {
    S.SWITCH_ON_DISABLED: Controlword.SHUTDOWN,
    S.READY_TO_SWITCH_ON: Controlword.SWITCH_ON,
    S.SWITCHED_ON: Controlword.ENABLE_OPERATION,
    S.QUICK_STOP_ACTIVE: Controlword.DISABLE_VOLTAGE,
    S.NOT_READY_TO_SWITCH_ON: None,  # the drive leaves it by itself
    S.FAULT_REACTION_ACTIVE: None,  # wait for Fault, then reset_faults()
}

# Host side: the state each ENABLE_PATH command should lead to (for timeouts and messages).
ENABLE_NEXT: dict[State, State] = {
    S.SWITCH_ON_DISABLED: S.READY_TO_SWITCH_ON,
    S.READY_TO_SWITCH_ON: S.SWITCHED_ON,
    S.SWITCHED_ON: S.OPERATION_ENABLED,
    S.QUICK_STOP_ACTIVE: S.SWITCH_ON_DISABLED,
}


def describe_statusword(statusword: int) -> str:
    state = decode_statusword(statusword)
    flags = [name for bit, name in ((SW_WARNING, "warning"), (SW_TARGET_REACHED, "target_reached"),
                                     (SW_INTERNAL_LIMIT, "limit"), (SW_OMS12, "bit12"),
                                     (SW_OMS13, "bit13")) if statusword & bit]
    return f"0x{statusword:04X} ({state.value}{', ' + ', '.join(flags) if flags else ''})"


STATE_MEMO: dict[int, State] = {}  # statusword -> State (at most 65536 entries)


def state_of(statusword: int) -> State:
    """:func:`decode_statusword` through a memo (the cycle thread decodes 4 words a cycle)."""
    st = STATE_MEMO.get(statusword)
    if st is None:
        st = STATE_MEMO[statusword] = decode_statusword(statusword)
    return st
