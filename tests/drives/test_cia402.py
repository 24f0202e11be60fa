"""The CiA 402 state machine against the profile's tables.

Reference: IEC 61800-7-201:2015 (= CiA 402-2) §6.2 — the state machine figure with transitions 0–16, the
controlword command table and the statusword state table. The statuswords below are the table's patterns with
bit 4 (voltage enabled) and bit 9 (remote) set, as the emulator reports them.
"""

from __future__ import annotations

import pytest

from services.drives import cia402
from services.drives.cia402 import Command, Machine, State

# controlwords of the command table (IEC 61800-7-201 Table "Command coding")
SHUTDOWN = 0x06
SWITCH_ON = 0x07
ENABLE_OPERATION = 0x0F
DISABLE_VOLTAGE = 0x00
QUICK_STOP = 0x02
DISABLE_OPERATION = 0x07
FAULT_RESET = 0x80

# statusword (bits 0–6) of each state, from the statusword table; bit 4 voltage enabled, bit 9 remote added
SW = {
    State.NOT_READY_TO_SWITCH_ON: 0x0210,
    State.SWITCH_ON_DISABLED: 0x0250,
    State.READY_TO_SWITCH_ON: 0x0231,
    State.SWITCHED_ON: 0x0233,
    State.OPERATION_ENABLED: 0x0237,
    State.QUICK_STOP_ACTIVE: 0x0217,
    State.FAULT_REACTION_ACTIVE: 0x021F,
    State.FAULT: 0x0218,
}

# controlword paths from Switch on disabled into each state
PATH = {
    State.SWITCH_ON_DISABLED: [],
    State.READY_TO_SWITCH_ON: [SHUTDOWN],
    State.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
    State.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION],
    State.QUICK_STOP_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, QUICK_STOP],
}


def drive(cws: list[int], m: Machine | None = None, option: int = 2) -> Machine:
    m = m if m is not None else cia402.initial()
    for cw in cws:
        m = cia402.apply_controlword(m, cw, option)
    return m


def sw(m: Machine) -> int:
    return cia402.statusword(m.state)


@pytest.mark.parametrize(
    ("start", "cw", "option", "end", "number"),
    [
        (State.SWITCH_ON_DISABLED, SHUTDOWN, 2, State.READY_TO_SWITCH_ON, 2),
        (State.SWITCH_ON_DISABLED, 0x0E, 2, State.READY_TO_SWITCH_ON, 2),       # bit 3 irrelevant for shutdown
        (State.READY_TO_SWITCH_ON, SWITCH_ON, 2, State.SWITCHED_ON, 3),
        (State.SWITCHED_ON, ENABLE_OPERATION, 2, State.OPERATION_ENABLED, 4),
        (State.READY_TO_SWITCH_ON, ENABLE_OPERATION, 2, State.OPERATION_ENABLED, 4),   # 3 + 4
        (State.OPERATION_ENABLED, DISABLE_OPERATION, 2, State.SWITCHED_ON, 5),
        (State.SWITCHED_ON, SHUTDOWN, 2, State.READY_TO_SWITCH_ON, 6),
        (State.READY_TO_SWITCH_ON, QUICK_STOP, 2, State.SWITCH_ON_DISABLED, 7),
        (State.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, 2, State.SWITCH_ON_DISABLED, 7),
        (State.OPERATION_ENABLED, SHUTDOWN, 2, State.READY_TO_SWITCH_ON, 8),
        (State.OPERATION_ENABLED, DISABLE_VOLTAGE, 2, State.SWITCH_ON_DISABLED, 9),
        (State.OPERATION_ENABLED, 0x0D, 2, State.SWITCH_ON_DISABLED, 9),        # 0 x x 0 x
        (State.SWITCHED_ON, DISABLE_VOLTAGE, 2, State.SWITCH_ON_DISABLED, 10),
        (State.SWITCHED_ON, QUICK_STOP, 2, State.SWITCH_ON_DISABLED, 10),
        (State.OPERATION_ENABLED, QUICK_STOP, 2, State.QUICK_STOP_ACTIVE, 11),
        (State.OPERATION_ENABLED, 0x0B, 2, State.QUICK_STOP_ACTIVE, 11),        # 0 x 0 1 x
        (State.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, 2, State.SWITCH_ON_DISABLED, 12),
        (State.QUICK_STOP_ACTIVE, ENABLE_OPERATION, 6, State.OPERATION_ENABLED, 16),
        (State.QUICK_STOP_ACTIVE, ENABLE_OPERATION, 5, State.OPERATION_ENABLED, 16),
    ],
)
def test_every_commanded_transition(start: State, cw: int, option: int, end: State, number: int) -> None:
    m = drive(PATH[start], option=option)
    assert m.state is start and sw(m) == SW[start]
    m = cia402.apply_controlword(m, cw, option)
    assert m.state is end
    assert m.transition == number
    assert sw(m) == SW[end]
    assert m.refused == 0


def test_boot_transitions_0_and_1() -> None:
    m = cia402.initial(self_test_done=False)
    assert m.state is State.NOT_READY_TO_SWITCH_ON and m.transition == 0 and sw(m) == SW[m.state]
    assert cia402.apply_controlword(m, SHUTDOWN).state is State.NOT_READY_TO_SWITCH_ON   # no command acts yet
    m = cia402.self_test_passed(m)
    assert m.state is State.SWITCH_ON_DISABLED and m.transition == 1 and sw(m) == 0x0250


@pytest.mark.parametrize("start", list(PATH))
def test_fault_transitions_13_14_15(start: State) -> None:
    m = cia402.fault(drive(PATH[start]))
    assert (m.state, m.transition, sw(m)) == (State.FAULT_REACTION_ACTIVE, 13, 0x021F)
    m = cia402.apply_controlword(m, FAULT_RESET)          # no command acts during the fault reaction
    assert m.state is State.FAULT_REACTION_ACTIVE
    m = cia402.apply_controlword(cia402.fault_reaction_done(m), 0x00)
    assert (m.state, m.transition, sw(m)) == (State.FAULT, 14, 0x0218)
    for cw in (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION):    # only a fault reset leaves Fault
        m = cia402.apply_controlword(m, cw)
        assert m.state is State.FAULT
    m = cia402.apply_controlword(m, FAULT_RESET | ENABLE_OPERATION)
    assert (m.state, m.transition, sw(m)) == (State.SWITCH_ON_DISABLED, 15, 0x0250)


def test_fault_reset_acts_on_the_rising_edge_only() -> None:
    m = cia402.fault_reaction_done(cia402.fault(cia402.initial()))
    m = cia402.apply_controlword(m, FAULT_RESET)
    assert m.state is State.SWITCH_ON_DISABLED
    m = cia402.fault_reaction_done(cia402.fault(m))
    m = cia402.apply_controlword(m, FAULT_RESET)          # bit 7 still 1: no edge
    assert m.state is State.FAULT
    m = cia402.apply_controlword(cia402.apply_controlword(m, 0x00), FAULT_RESET)
    assert m.state is State.SWITCH_ON_DISABLED
    # while bit 7 is held no other command is decoded
    assert cia402.apply_controlword(m, FAULT_RESET | SHUTDOWN).state is State.SWITCH_ON_DISABLED


@pytest.mark.parametrize(
    ("start", "cw"),
    [
        (State.SWITCH_ON_DISABLED, SWITCH_ON),
        (State.SWITCH_ON_DISABLED, ENABLE_OPERATION),
        (State.QUICK_STOP_ACTIVE, SHUTDOWN),
        (State.QUICK_STOP_ACTIVE, SWITCH_ON),
        (State.QUICK_STOP_ACTIVE, ENABLE_OPERATION),     # 16 needs option code 5..8; 2 is the default
    ],
)
def test_invalid_transitions_are_refused(start: State, cw: int) -> None:
    m = drive(PATH[start])
    before = m.state
    m2 = cia402.apply_controlword(m, cw)
    assert m2.state is before and sw(m2) == SW[before]
    assert m2.refused == m.refused + 1
    assert cia402.apply_controlword(m2, cw).refused == m2.refused   # the same controlword repeated: counted once


def test_repeated_commands_of_the_current_state_are_not_refused() -> None:
    m = drive(PATH[State.OPERATION_ENABLED] + [ENABLE_OPERATION] * 5)
    assert m.state is State.OPERATION_ENABLED and m.refused == 0


@pytest.mark.parametrize(("option", "after_ramp"), [(1, State.SWITCH_ON_DISABLED), (2, State.SWITCH_ON_DISABLED),
                                                    (3, State.SWITCH_ON_DISABLED), (4, State.SWITCH_ON_DISABLED),
                                                    (5, State.QUICK_STOP_ACTIVE), (6, State.QUICK_STOP_ACTIVE),
                                                    (7, State.QUICK_STOP_ACTIVE), (8, State.QUICK_STOP_ACTIVE)])
def test_quick_stop_option_codes(option: int, after_ramp: State) -> None:
    m = drive(PATH[State.QUICK_STOP_ACTIVE], option=option)
    assert m.state is State.QUICK_STOP_ACTIVE and sw(m) == 0x0217
    m = cia402.quick_stop_done(m, option)
    assert m.state is after_ramp
    if after_ramp is State.SWITCH_ON_DISABLED:
        assert m.transition == 12
    else:
        assert cia402.apply_controlword(m, ENABLE_OPERATION, option).transition == 16


def test_quick_stop_option_0_disables_at_once() -> None:
    m = drive(PATH[State.OPERATION_ENABLED] + [QUICK_STOP], option=0)
    assert (m.state, m.transition) == (State.SWITCH_ON_DISABLED, 12)


def test_decode_command_table() -> None:
    assert cia402.decode(0x06) is Command.SHUTDOWN
    assert cia402.decode(0x07) is Command.SWITCH_ON
    assert cia402.decode(0x0F) is Command.ENABLE_OPERATION
    assert cia402.decode(0x00) is Command.DISABLE_VOLTAGE
    assert cia402.decode(0x05) is Command.DISABLE_VOLTAGE
    assert cia402.decode(0x02) is Command.QUICK_STOP
    assert cia402.decode(0x80, previous=0x00) is Command.FAULT_RESET
    assert cia402.decode(0x80, previous=0x80) is Command.NONE


def test_statusword_extra_bits_and_master_view() -> None:
    s = cia402.statusword(State.OPERATION_ENABLED, target_reached=True, internal_limit=True, oms12=True,
                          oms13=True, warning=True)
    assert s == 0x0237 | 0x0400 | 0x0800 | 0x1000 | 0x2000 | 0x0080
    for state, word in SW.items():
        assert cia402.state_of_statusword(word) is state
        assert cia402.state_of_statusword(word & ~0x0210) is state   # without voltage/remote
    assert cia402.statusword(State.SWITCHED_ON, voltage=False, remote=False) == 0x0023
