"""The CiA 402 power drive system state machine (pure).

Source: CiA 402-2 / IEC 61800-7-201:2015 §6.2 "Device control" — Figure "State machine" (transitions 0–16),
the controlword command table (bits 7, 3, 2, 1, 0) and the statusword state table (bits 6, 5, 3, 2, 1, 0),
and the quick stop option code 0x605A.

States and statusword (x = irrelevant)::

    Not ready to switch on   xxxx xxxx x0xx 0000
    Switch on disabled       xxxx xxxx x1xx 0000
    Ready to switch on       xxxx xxxx x01x 0001
    Switched on              xxxx xxxx x01x 0011
    Operation enabled        xxxx xxxx x01x 0111
    Quick stop active        xxxx xxxx x00x 0111
    Fault reaction active    xxxx xxxx x0xx 1111
    Fault                    xxxx xxxx x0xx 1000

Commands (controlword bits 7 fault reset, 3 enable operation, 2 quick stop (active low), 1 enable voltage,
0 switch on)::

    Shutdown            0 x 1 1 0    transitions 2, 6, 8
    Switch on           0 0 1 1 1    3           (the same bits mean "disable operation", 5)
    Enable operation    0 1 1 1 1    4, 16       (3 + 4 from Ready to switch on)
    Disable voltage     0 x x 0 x    7, 9, 10, 12
    Quick stop          0 x 0 1 x    7, 10, 11
    Fault reset         0 → 1        15          (rising edge of bit 7; the other bits are irrelevant)

Transitions not in this table are refused: the state is unchanged and :attr:`Machine.refused` counts them
(once per controlword change, since masters repeat the controlword in every RPDO). While bit 7 is held at 1 no
other command is decoded (every command of the table has bit 7 = 0).

Quick stop option code (0x605A): 0 disable the drive function at once (12 follows 11 immediately); 1–4 slow down
(on the slow-down ramp, the quick stop ramp, the current limit, the voltage limit) and then transit to Switch on
disabled (12, :func:`quick_stop_done`); 5–8 slow down the same ways and stay in Quick stop active, from which
Enable operation returns to Operation enabled (16).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

from services.drives.objects import (
    CW_FAULT_RESET,
    SW_FAULT,
    SW_INTERNAL_LIMIT,
    SW_OMS12,
    SW_OMS13,
    SW_OPERATION_ENABLED,
    SW_QUICK_STOP,
    SW_READY_TO_SWITCH_ON,
    SW_REMOTE,
    SW_SWITCH_ON_DISABLED,
    SW_SWITCHED_ON,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    SW_WARNING,
)


class State(IntEnum):
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class Command(IntEnum):
    NONE = 0               # bit 7 held at 1, or no command
    SHUTDOWN = 1
    SWITCH_ON = 2          # also "disable operation"
    ENABLE_OPERATION = 3   # also "switch on + enable operation"
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    FAULT_RESET = 6


STATE_NAMES: dict[State, str] = {
    State.NOT_READY_TO_SWITCH_ON: "Not ready to switch on",
    State.SWITCH_ON_DISABLED: "Switch on disabled",
    State.READY_TO_SWITCH_ON: "Ready to switch on",
    State.SWITCHED_ON: "Switched on",
    State.OPERATION_ENABLED: "Operation enabled",
    State.QUICK_STOP_ACTIVE: "Quick stop active",
    State.FAULT_REACTION_ACTIVE: "Fault reaction active",
    State.FAULT: "Fault",
}

# statusword bits 0, 1, 2, 3, 5, 6 of each state (the table in the module docstring); mask 0x006F
STATE_BITS: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED,
    State.READY_TO_SWITCH_ON: SW_QUICK_STOP | SW_READY_TO_SWITCH_ON,
    State.SWITCHED_ON: SW_QUICK_STOP | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON,
    State.OPERATION_ENABLED: SW_QUICK_STOP | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON,
    State.QUICK_STOP_ACTIVE: SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON,
    State.FAULT_REACTION_ACTIVE: SW_FAULT | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON,
    State.FAULT: SW_FAULT,
}
STATE_MASK = 0x006F
# the mask under which each state is recognised in a statusword (IEC 61800-7-201 statusword table)
STATE_DETECT: dict[State, tuple[int, int]] = {
    State.NOT_READY_TO_SWITCH_ON: (0x004F, 0x0000),
    State.SWITCH_ON_DISABLED: (0x004F, 0x0040),
    State.READY_TO_SWITCH_ON: (0x006F, 0x0021),
    State.SWITCHED_ON: (0x006F, 0x0023),
    State.OPERATION_ENABLED: (0x006F, 0x0027),
    State.QUICK_STOP_ACTIVE: (0x006F, 0x0007),
    State.FAULT_REACTION_ACTIVE: (0x004F, 0x000F),
    State.FAULT: (0x004F, 0x0008),
}

# (state, command) → (next state, transition number). 3 + 4: "switch on + enable operation" from Ready.
TRANSITIONS: dict[tuple[State, Command], tuple[State, int]] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 2),
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): (State.SWITCHED_ON, 3),
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.OPERATION_ENABLED, Command.SWITCH_ON): (State.SWITCHED_ON, 5),
    (State.SWITCHED_ON, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 6),
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 7),
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 7),
    (State.OPERATION_ENABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 8),
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 9),
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 10),
    (State.SWITCHED_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 10),
    (State.OPERATION_ENABLED, Command.QUICK_STOP): (State.QUICK_STOP_ACTIVE, 11),
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 12),
    # 16 (Quick stop active → Operation enabled) only with option codes 5–8: see apply_controlword
    (State.FAULT, Command.FAULT_RESET): (State.SWITCH_ON_DISABLED, 15),
}
# commands that keep a state as it is (a master repeating its last command is not refused)
STEADY: frozenset[tuple[State, Command]] = frozenset({
    (State.SWITCH_ON_DISABLED, Command.DISABLE_VOLTAGE),
    (State.SWITCH_ON_DISABLED, Command.QUICK_STOP),
    (State.READY_TO_SWITCH_ON, Command.SHUTDOWN),
    (State.SWITCHED_ON, Command.SWITCH_ON),
    (State.OPERATION_ENABLED, Command.ENABLE_OPERATION),
    (State.QUICK_STOP_ACTIVE, Command.QUICK_STOP),
})

ENABLED_STATES = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE})
"""States in which the drive function (the power stage) is on."""


def decode(controlword: int, previous: int = 0) -> Command:
    """The command of ``controlword`` (IEC 61800-7-201 controlword table); ``previous`` gives the bit 7 edge."""
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET if not previous & CW_FAULT_RESET else Command.NONE
    if not controlword & 0x02:
        return Command.DISABLE_VOLTAGE          # 0 x x 0 x
    if not controlword & 0x04:
        return Command.QUICK_STOP               # 0 x 0 1 x
    if not controlword & 0x01:
        return Command.SHUTDOWN                 # 0 x 1 1 0
    if controlword & 0x08:
        return Command.ENABLE_OPERATION         # 0 1 1 1 1
    return Command.SWITCH_ON                    # 0 0 1 1 1


class Machine(NamedTuple):
    """State of one drive's state machine."""

    state: State = State.SWITCH_ON_DISABLED
    controlword: int = 0
    """Last controlword applied (for the fault-reset edge)."""
    transition: int = 1
    """Number of the last transition taken (0 start, 1 self-test done, … 16)."""
    refused: int = 0
    """Commands refused because the profile defines no such transition from the state they arrived in."""


def initial(self_test_done: bool = True) -> Machine:
    """After power-on (transition 0) and, unless ``self_test_done`` is False, the self-test (transition 1)."""
    if self_test_done:
        return Machine(State.SWITCH_ON_DISABLED, 0, 1, 0)
    return Machine(State.NOT_READY_TO_SWITCH_ON, 0, 0, 0)


def self_test_passed(m: Machine) -> Machine:
    """Transition 1 (automatic): Not ready to switch on → Switch on disabled."""
    if m.state is State.NOT_READY_TO_SWITCH_ON:
        return m._replace(state=State.SWITCH_ON_DISABLED, transition=1)
    return m


def apply_controlword(m: Machine, controlword: int, quick_stop_option: int = 2) -> Machine:
    """Apply a controlword (from SDO or RPDO). Invalid transitions leave the state unchanged (counted)."""
    cw = controlword & 0xFFFF
    cmd = decode(cw, m.controlword)
    changed = cw != m.controlword
    s = m.state
    if cmd is Command.NONE or s in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
        return m._replace(controlword=cw)
    if s is State.FAULT and cmd is not Command.FAULT_RESET:
        return m._replace(controlword=cw)        # a fault is only left by a fault reset
    nxt = TRANSITIONS.get((s, cmd))
    if nxt is None and s is State.QUICK_STOP_ACTIVE and cmd is Command.ENABLE_OPERATION and 5 <= quick_stop_option <= 8:
        nxt = (State.OPERATION_ENABLED, 16)
    if nxt is not None:
        state, number = nxt
        if number == 11 and quick_stop_option == 0:
            state, number = State.SWITCH_ON_DISABLED, 12   # option 0: drive function disabled at once
        return Machine(state, cw, number, m.refused)
    if (s, cmd) in STEADY or cmd is Command.FAULT_RESET or not changed:
        return m._replace(controlword=cw)
    return m._replace(controlword=cw, refused=m.refused + 1)


def quick_stop_done(m: Machine, quick_stop_option: int = 2) -> Machine:
    """The quick stop ramp is finished: transition 12 for option codes 0–4; codes 5–8 stay in Quick stop active."""
    if m.state is State.QUICK_STOP_ACTIVE and quick_stop_option <= 4:
        return m._replace(state=State.SWITCH_ON_DISABLED, transition=12)
    return m


def fault(m: Machine) -> Machine:
    """Transition 13: a fault occurred (from any state but the two fault states)."""
    if m.state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
        return m
    return m._replace(state=State.FAULT_REACTION_ACTIVE, transition=13)


def fault_reaction_done(m: Machine) -> Machine:
    """Transition 14 (automatic): the fault reaction is complete, Fault reaction active → Fault."""
    if m.state is State.FAULT_REACTION_ACTIVE:
        return m._replace(state=State.FAULT, transition=14)
    return m


def statusword(state: State, *, voltage: bool = True, warning: bool = False, remote: bool = True,
               target_reached: bool = False, internal_limit: bool = False, oms12: bool = False,
               oms13: bool = False) -> int:
    """The statusword of ``state`` with the other bits as given (bit 4 voltage enabled, 7 warning, 9 remote,
    10 target reached, 11 internal limit active, 12/13 operation-mode specific: CSP 12 target used / 13 following
    error, CST 12 target used)."""
    sw = STATE_BITS[state]
    if voltage:
        sw |= SW_VOLTAGE_ENABLED
    if warning:
        sw |= SW_WARNING
    if remote:
        sw |= SW_REMOTE
    if target_reached:
        sw |= SW_TARGET_REACHED
    if internal_limit:
        sw |= SW_INTERNAL_LIMIT
    if oms12:
        sw |= SW_OMS12
    if oms13:
        sw |= SW_OMS13
    return sw


def state_of_statusword(sw: int) -> State | None:
    """The state a statusword shows (a master's view), or None for a pattern the profile does not define."""
    for state, (mask, value) in STATE_DETECT.items():
        if sw & mask == value:
            return state
    return None


def enabled(state: State) -> bool:
    """True when the power stage is on (Operation enabled, Quick stop active, Fault reaction active)."""
    return state in ENABLED_STATES
