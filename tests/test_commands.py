"""Command forms, encoders, the retry policy and copies for loss: pure functions, no machine.

The hand-over machine that sends them is tested in ``test_handover.py``, against ``simlink``'s
autopilot rather than a hand-written plane.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.mav.profiles import ARDUPLANE, PX4, PX4_AUTO_MISSION
from groundstation.mav.codec import (POSITION_ONLY_TYPE_MASK, encode_do_set_mode, encode_guided_item,
                                     encode_position_target, encode_reposition, encode_set_mode)
from groundstation.mav.commands import RetryPolicy, Target, copies_for_loss

AUTO, GUIDED = 10, 15
T1 = Target(-35.3600, 149.1600, 100.0)


def test_encoders_carry_the_absolute_point_in_the_relative_alt_frame():
    gi = encode_guided_item(T1, 1, 1)
    assert (gi.current, gi.frame, gi.command, gi.seq) == (
        2, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0)
    assert (gi.x, gi.y, gi.z, gi.mission_type) == (-353600000, 1491600000, 100.0, mavlink.MAV_MISSION_TYPE_MISSION)

    rp = encode_reposition(T1, 1, 1)
    assert (rp.command, rp.frame) == (mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert int(rp.param2) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert (rp.x, rp.y, rp.z) == (-353600000, 1491600000, 100.0)

    pt = encode_position_target(T1, 1, 1, time_boot_ms=1234)
    assert pt.type_mask == POSITION_ONLY_TYPE_MASK == 0x0DF8
    assert pt.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (pt.lat_int, pt.lon_int, pt.alt) == (-353600000, 1491600000, 100.0)
    # position kept: the x/y/z ignore bits are clear
    assert not pt.type_mask & (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                               | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)

    sm = encode_do_set_mode(GUIDED, 1, 1, confirmation=2)
    assert (sm.command, sm.param1, sm.param2, sm.confirmation) == (
        mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 15.0, 2)
    legacy = encode_set_mode(AUTO, 1)
    assert (legacy.base_mode, legacy.custom_mode) == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10)


def test_target_rejects_impossible_points():
    with pytest.raises(ValueError):
        Target(91.0, 0.0, 100.0)
    with pytest.raises(ValueError):
        Target(0.0, 0.0, float("nan"))


def test_backoff_is_exponential_capped_and_floored_by_rtt():
    p = RetryPolicy(base=0.5, cap=4.0, multiplier=2.0, max_attempts=6)
    assert [p.timeout(n) for n in range(1, 7)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    assert p.timeout(1, srtt=1.5) == 3.0


def test_copies_for_loss_is_the_least_count_reaching_99_percent_delivery():
    assert [copies_for_loss(x) for x in (0.0, 0.01, 0.049)] == [1, 1, 1]   # below the 5 % floor
    assert copies_for_loss(0.1) == 2          # 1 - 0.1**2 = 0.99
    assert copies_for_loss(0.2) == 3          # 0.2**2 = 0.04 misses 99 %, 0.2**3 does not
    assert copies_for_loss(0.3) == 3          # would need 4: capped
    assert copies_for_loss(0.3, cap=5) == 4
    assert copies_for_loss(1.0) == 3 and copies_for_loss(float("nan")) == 1


def test_px4_reads_do_set_mode_as_main_and_sub_mode():
    # Commander::handle_command (VEHICLE_CMD_DO_SET_MODE): param2 main mode, param3 sub mode
    sm = encode_do_set_mode(PX4_AUTO_MISSION, 1, 1, params=PX4.set_mode_params(PX4_AUTO_MISSION))
    assert (sm.param2, sm.param3) == (4.0, 4.0)
    assert ARDUPLANE.set_mode_params(GUIDED) == (15.0, 0.0)
    assert ARDUPLANE.name_of(15) == "GUIDED" and ARDUPLANE.name_of(10) == "AUTO"
    assert PX4.name_of(PX4_AUTO_MISSION) == "AUTO_MISSION"
