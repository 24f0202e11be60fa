"""The EDS files load with canopen, carry the contract's objects, and give the right scale factors."""

from __future__ import annotations

import argparse
import math
import struct

import canopen
import pytest

from services.common import canbus
from services.drives import objects
from services.drives.objects import AxisScale, Mapped


@pytest.mark.parametrize("axis", objects.AXES)
def test_eds_loads_with_canopen(axis: str) -> None:
    od = canopen.objectdictionary.import_od(str(objects.eds_path(axis)), objects.NODE_IDS[axis])
    read = objects.od_reader(od)
    node = objects.NODE_IDS[axis]
    assert read(objects.DEVICE_TYPE, 0) == 0x00020192
    assert read(objects.COB_ID_SYNC, 0) == 0x80
    assert read(objects.COB_ID_EMCY, 0) == 0x80 + node
    assert read(objects.PRODUCER_HEARTBEAT, 0) == 10
    assert read(objects.RPDO1_COMM, 1) == 0x200 + node
    assert read(objects.TPDO1_COMM, 1) == 0x180 + node
    assert read(objects.TPDO2_COMM, 1) == 0x280 + node
    for comm in (objects.RPDO1_COMM, objects.TPDO1_COMM, objects.TPDO2_COMM):
        assert read(comm, 2) == 1                    # synchronous, every SYNC
    mode = objects.AXIS_MODES[axis]
    assert read(objects.SUPPORTED_DRIVE_MODES, 0) == objects.SUPPORTED_MODE_BITS[mode]
    for index in (objects.CONTROLWORD, objects.STATUSWORD, objects.POSITION_ACTUAL, objects.VELOCITY_ACTUAL,
                  objects.TORQUE_ACTUAL, objects.TARGET_POSITION, objects.TARGET_TORQUE):
        assert objects.od_variable(od, index).pdo_mappable


@pytest.mark.parametrize("axis", objects.AXES)
def test_default_pdo_layouts(axis: str) -> None:
    od = objects.load_od(axis)
    rpdo = objects.pdo_layout(od, objects.RPDO1_COMM, objects.RPDO1_MAP)
    tpdo1 = objects.pdo_layout(od, objects.TPDO1_COMM, objects.TPDO1_MAP)
    tpdo2 = objects.pdo_layout(od, objects.TPDO2_COMM, objects.TPDO2_MAP)
    assert rpdo.entries == objects.default_rpdo1(axis)
    assert (rpdo.fmt, rpdo.size) == (("<Hh", 4) if axis == "wheel" else ("<Hi", 6))
    assert (tpdo1.fmt, tpdo1.size, tpdo1.can_id) == ("<Hih", 8, 0x180 + objects.NODE_IDS[axis])
    assert (tpdo2.fmt, tpdo2.size) == ("<i", 4)
    assert tpdo1.valid and objects.mapped_from_value(0x60640020) == Mapped(0x6064, 0, 32)
    assert objects.mapping_value(Mapped(0x6041, 0, 16)) == 0x60410010
    assert struct.unpack(tpdo1.fmt, tpdo1.packer().pack(0x237, -5, -1)) == (0x237, -5, -1)


def test_bad_mappings_are_refused() -> None:
    od = objects.load_od("rail")
    with pytest.raises(objects.PdoMappingError, match="bits"):
        objects.check_mapping(od, (Mapped(0x6064, 0, 16),))
    with pytest.raises(objects.PdoMappingError, match="not in the object dictionary"):
        objects.check_mapping(od, (Mapped(0x6999, 0, 16),))
    with pytest.raises(objects.PdoMappingError, match="cannot be mapped"):
        objects.check_mapping(od, (Mapped(0x6065, 0, 32),))
    with pytest.raises(objects.PdoMappingError, match="exceeds 8 bytes"):
        objects.check_mapping(od, (Mapped(0x6064, 0, 32),) * 3)


def test_scale_factors() -> None:
    rail = AxisScale.from_od(objects.load_od("rail"))
    seat = AxisScale.from_od(objects.load_od("seat"))
    wheel = AxisScale.from_od(objects.load_od("wheel"))
    # rail: 0.025 m ball-screw pitch per motor revolution (N1 = 1), 4096 increments per revolution
    assert rail.per_increment == pytest.approx(0.025 / 4096, rel=1e-12)
    assert rail.to_increments(0.2) == round(0.2 / (0.025 / 4096)) == 32768
    # seat: N2 = 5 motor revolutions per screw turn; one 5 mm turn moves the 0.16 m lever by 0.005/0.16 rad
    assert seat.per_increment == pytest.approx((0.005 / 0.16) / (4096 * 5), rel=1e-6)
    # wheel: direct drive, 2π per 4096 increments (feed constant 6283185 µrad per revolution)
    assert wheel.per_increment == pytest.approx(2 * math.pi / 4096, rel=1e-6)
    assert rail.motor_rad_per_unit == pytest.approx(2 * math.pi / 0.025)
    assert seat.motor_rad_per_unit == pytest.approx(2 * math.pi * 5 / (0.005 / 0.16), rel=1e-6)
    assert rail.from_increments(4096) == pytest.approx(0.025)
    assert rail.torque_to_permille(rail.rated_torque) == 1000
    assert rail.torque_from_permille(500) == pytest.approx(rail.rated_torque / 2)
    assert rail.torque_to_permille(1e9) == 32767 and rail.current_to_permille(-1e9) == -32768


def test_axis_scale_rejects_zero_factors() -> None:
    with pytest.raises(ValueError, match="feed"):
        AxisScale(feed=0)


def test_frame_bits_worst_case_stuffing() -> None:
    # Davis et al. 2007: 135 bits for 8 data bytes (standard id), 55 for an empty frame, 160 extended with 8 bytes
    assert canbus.frame_bits(8) == 135
    assert canbus.frame_bits(0) == 55
    assert canbus.frame_bits(8, extended=True) == 160
    with pytest.raises(ValueError):
        canbus.frame_bits(9)


def test_can_options_round_trip() -> None:
    p = argparse.ArgumentParser()
    canbus.add_can_arguments(p)
    opts = canbus.can_options(p.parse_args([]))
    assert opts == canbus.CanOptions()
    assert opts.channel == "239.74.163.2" and opts.port == 43113
    vopts = canbus.can_options(p.parse_args(["--can-interface", "virtual"]))
    assert vopts.channel == "minisim"
    other = canbus.CanOptions(interface="udp_multicast", channel="239.74.163.3", bitrate=500_000, port=40000)
    assert canbus.can_options(p.parse_args(canbus.can_argv(other))) == other
    with pytest.raises(ValueError):
        canbus.CanOptions(interface="bogus")
