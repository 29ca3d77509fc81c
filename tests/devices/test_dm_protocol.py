from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from raiden_platform.devices import dm_protocol as dm
from raiden_platform.devices.dm_protocol import MOTOR_LIMITS, MotorModel

MODELS = st.sampled_from(list(MotorModel))


def _lsb(low: float, high: float, bits: int) -> float:
    return (high - low) / ((1 << bits) - 1)


def test_worked_example_from_the_protocol_sheet() -> None:
    frame = dm.encode_mit(dm.MitCommand(1.0, 0.0, 10.0, 1.0, 0.5), MOTOR_LIMITS[MotorModel.DM4310])
    assert frame.hex(" ") == "8a 3c 7f f0 51 33 38 65"


@given(
    model=MODELS,
    p=st.floats(-1.0, 1.0),
    v=st.floats(-1.0, 1.0),
    kp=st.floats(0.0, dm.KP_MAX),
    kd=st.floats(0.0, dm.KD_MAX),
    t=st.floats(-1.0, 1.0),
)
def test_mit_round_trip_within_one_lsb(
    model: MotorModel, p: float, v: float, kp: float, kd: float, t: float
) -> None:
    limits = MOTOR_LIMITS[model]
    command = dm.MitCommand(p * limits.p_max, v * limits.v_max, kp, kd, t * limits.t_max)
    decoded = dm.decode_mit(dm.encode_mit(command, limits), limits)
    fields = [
        (command.position_rad, decoded.position_rad, -limits.p_max, limits.p_max, 16),
        (command.velocity_rad_s, decoded.velocity_rad_s, -limits.v_max, limits.v_max, 12),
        (command.kp, decoded.kp, 0.0, dm.KP_MAX, 12),
        (command.kd, decoded.kd, 0.0, dm.KD_MAX, 12),
        (command.torque_nm, decoded.torque_nm, -limits.t_max, limits.t_max, 12),
    ]
    for sent, got, low, high, bits in fields:
        # Truncation: the decoded value is at most one LSB below what was sent, never above.
        assert sent - _lsb(low, high, bits) - 1e-9 <= got <= sent + 1e-9


@given(model=MODELS, scale=st.floats(1.0, 100.0))
def test_out_of_range_values_clamp(model: MotorModel, scale: float) -> None:
    limits = MOTOR_LIMITS[model]
    big = dm.MitCommand(limits.p_max * scale, limits.v_max * scale, 1e6, 1e6, limits.t_max * scale)
    decoded = dm.decode_mit(dm.encode_mit(big, limits), limits)
    assert decoded.position_rad == pytest.approx(limits.p_max)
    assert decoded.kp == pytest.approx(dm.KP_MAX) and decoded.kd == pytest.approx(dm.KD_MAX)
    small = dm.MitCommand(-limits.p_max * scale, -limits.v_max * scale, -1.0, -1.0, -1e9)
    decoded = dm.decode_mit(dm.encode_mit(small, limits), limits)
    assert decoded.position_rad == -limits.p_max and decoded.kp == 0.0 and decoded.kd == 0.0


@given(
    model=MODELS,
    motor_id=st.integers(1, 15),
    status=st.sampled_from([s.value for s in dm.MotorStatus]),
    p=st.floats(-1.0, 1.0),
    v=st.floats(-1.0, 1.0),
    t=st.floats(-1.0, 1.0),
    mos=st.integers(0, 255),
    rotor=st.integers(0, 255),
)
def test_feedback_round_trip(
    model: MotorModel, motor_id: int, status: int, p: float, v: float, t: float,
    mos: int, rotor: int,
) -> None:  # fmt: skip
    limits = MOTOR_LIMITS[model]
    sent = dm.MotorFeedback(
        motor_id, status, p * limits.p_max, v * limits.v_max, t * limits.t_max, mos, rotor
    )
    got = dm.decode_feedback(dm.encode_feedback(sent, limits), limits)
    assert (got.motor_id, got.status, got.mos_temp_c, got.rotor_temp_c) == (
        motor_id, status, mos, rotor,
    )  # fmt: skip
    # Read at the centre of the step the truncating encoder put it in: within half an LSB.
    half = 0.5 + 1e-9
    assert abs(got.position_rad - sent.position_rad) <= half * _lsb(-limits.p_max, limits.p_max, 16)
    assert abs(got.velocity_rad_s - sent.velocity_rad_s) <= half * _lsb(
        -limits.v_max, limits.v_max, 12
    )
    assert abs(got.torque_nm - sent.torque_nm) <= half * _lsb(-limits.t_max, limits.t_max, 12)


def test_feedback_read_at_the_step_centre_has_no_bias() -> None:
    """Over many positions the truncation's half-LSB bias is gone (plain §4.2 decode: -0.5)."""
    limits = MOTOR_LIMITS[MotorModel.DM4340]
    lsb = _lsb(-limits.p_max, limits.p_max, 16)
    sent = np.random.default_rng(0).uniform(-2.0, 2.0, 2000)
    frames = [dm.encode_feedback(dm.MotorFeedback(1, 1, p, 0.0, 0.0, 30, 30), limits)
              for p in sent]  # fmt: skip
    got = np.array([dm.decode_feedback(f, limits).position_rad for f in frames])
    assert abs(np.mean(got - sent)) < 0.05 * lsb


def test_feedback_at_the_end_of_the_range_stays_in_the_range() -> None:
    """The centre decode of the top and bottom codes is clamped to the model's range."""
    limits = MOTOR_LIMITS[MotorModel.DM4340]
    top = dm.decode_feedback(bytes([0x11, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 30, 30]), limits)
    assert top.position_rad == limits.p_max
    assert top.velocity_rad_s == limits.v_max and top.torque_nm == limits.t_max
    bottom = dm.decode_feedback(bytes([0x11, 0, 0, 0, 0, 0, 30, 30]), limits)
    lsb = _lsb(-limits.p_max, limits.p_max, 16)
    assert -limits.p_max < bottom.position_rad < -limits.p_max + lsb


def test_feedback_byte_layout() -> None:
    limits = MOTOR_LIMITS[MotorModel.DM4340]
    frame = dm.encode_feedback(dm.MotorFeedback(3, 0xA, 0.0, 0.0, 0.0, 41, 57), limits)
    assert frame[0] == 0xA3  # status in the high nibble, id in the low nibble
    assert frame[6:] == bytes([41, 57])


def test_zero_is_not_exactly_zero_after_truncation() -> None:
    limits = MOTOR_LIMITS[MotorModel.DM4310]
    assert dm.float_to_uint(0.0, -limits.v_max, limits.v_max, 12) == 2047  # sheet §4.2
    assert dm.float_to_uint(0.0, -limits.p_max, limits.p_max, 16) == 32767


def test_special_frames() -> None:
    for command in dm.SpecialCommand:
        frame = dm.special_frame(command)
        assert frame[:7] == b"\xff" * 7 and dm.parse_special(frame) is command
    assert dm.parse_special(b"\xff" * 7 + b"\x00") is None
    assert dm.parse_special(bytes(8)) is None


def test_refresh_frames() -> None:
    assert dm.parse_refresh(dm.refresh_frame(5)) == 5
    assert dm.parse_refresh(bytes(8)) is None
    assert dm.reply_id(7) == 0x17


def test_status_descriptions() -> None:
    assert dm.describe_status(0xA) == "over current"
    assert dm.describe_status(0xD) == "lost communication"
    assert "unknown" in dm.describe_status(0x3)


@given(
    position=st.integers(-32768, 32767),
    velocity=st.integers(-32768, 32767),
    inputs=st.integers(0, 255),
)
def test_handle_report_round_trip(position: int, velocity: int, inputs: int) -> None:
    report = dm.HandleReport(1, position, velocity, inputs)
    assert dm.decode_handle_report(dm.encode_handle_report(report)) == report
    assert 0.0 <= report.trigger <= 1.0
    assert report.top_button == bool(inputs & 1)
    assert report.bottom_button == bool(inputs & 2)  # bit 2 and up never leak in


@given(st.floats(0.0, 1.0))
def test_trigger_counts_round_trip(trigger: float) -> None:
    report = dm.HandleReport(1, dm.trigger_to_counts(trigger), 0, 0)
    assert report.trigger == pytest.approx(trigger, abs=2 * 3.1416 / 4096 / 0.7)


def test_malformed_frames_raise() -> None:
    limits = MOTOR_LIMITS[MotorModel.DM4310]
    with pytest.raises(ValueError, match="8 bytes"):
        dm.decode_feedback(b"\x00" * 7, limits)
    with pytest.raises(ValueError, match="8 bytes"):
        dm.decode_mit(b"\x00" * 9, limits)
    with pytest.raises(ValueError, match="6 bytes"):
        dm.decode_handle_report(b"\x00" * 5)
