"""DaMiao (DM) motor frames in MIT mode, and the YAM teaching-handle frames. Pure: bytes in,
values out; no python-can. Facts from ../shared/reference/dm-motor-can-protocol.md (§ numbers
below refer to it).

Both directions are implemented (command and feedback), because the simulator answers with
exactly the frames a real motor sends.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum, StrEnum

POSITION_BITS = 16
VELOCITY_BITS = 12
GAIN_BITS = 12
TORQUE_BITS = 12
KP_MAX = 500.0
KD_MAX = 5.0
#: Replies come back on motor id + 0x10 on a YAM (i2rt's ReceiveMode.p16, §2).
REPLY_ID_OFFSET = 0x10
#: Register access (read/write/save/refresh) for every motor goes to this id (§7).
REGISTER_ID = 0x7FF
REGISTER_REFRESH = 0xCC


class MotorModel(StrEnum):
    DM4310 = "DM4310"
    DM4340 = "DM4340"
    DM8009 = "DM8009"
    DM6248 = "DM6248"
    DM3507 = "DM3507"
    DMH6215MIT = "DMH6215MIT"


@dataclass(frozen=True, slots=True)
class MotorLimits:
    """Host-side scaling of the MIT fields; must match the motor's PMAX/VMAX/TMAX registers."""

    p_max: float
    v_max: float
    t_max: float


# i2rt's MotorType constants (§4.3). DM4340 uses V_MAX 10 as i2rt does (the vendor table says 8;
# read RID 22 on a real motor to be sure).
MOTOR_LIMITS: dict[MotorModel, MotorLimits] = {
    MotorModel.DM4310: MotorLimits(12.5, 30.0, 10.0),
    MotorModel.DM4340: MotorLimits(12.5, 10.0, 28.0),
    MotorModel.DM8009: MotorLimits(12.5, 45.0, 54.0),
    MotorModel.DM6248: MotorLimits(12.5, 20.0, 120.0),
    MotorModel.DM3507: MotorLimits(12.5, 50.0, 5.0),
    MotorModel.DMH6215MIT: MotorLimits(12.5, 45.0, 10.0),
}


class MotorStatus(IntEnum):
    """The status nibble of a feedback frame (§6)."""

    DISABLED = 0x0
    ENABLED = 0x1
    OVER_VOLTAGE = 0x8
    UNDER_VOLTAGE = 0x9
    OVER_CURRENT = 0xA
    MOSFET_OVER_TEMPERATURE = 0xB
    ROTOR_OVER_TEMPERATURE = 0xC
    LOST_COMMUNICATION = 0xD
    OVERLOAD = 0xE


def describe_status(code: int) -> str:
    try:
        return MotorStatus(code).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown status 0x{code:X}"


class SpecialCommand(IntEnum):
    """Byte 7 of the all-0xFF special frames (§3)."""

    ENABLE = 0xFC
    DISABLE = 0xFD
    SET_ZERO = 0xFE
    CLEAR_ERROR = 0xFB


@dataclass(frozen=True, slots=True)
class MitCommand:
    position_rad: float = 0.0
    velocity_rad_s: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque_nm: float = 0.0


@dataclass(frozen=True, slots=True)
class MotorFeedback:
    motor_id: int  # low 4 bits of the motor's CAN id, as the frame carries it
    status: int
    position_rad: float
    velocity_rad_s: float
    torque_nm: float
    mos_temp_c: float
    rotor_temp_c: float


def float_to_uint(value: float, low: float, high: float, bits: int) -> int:
    """Clamp into [low, high] and map linearly onto 0..2^bits-1, truncating as the motors'
    reference drivers do (§4.2)."""
    value = min(max(value, low), high)
    return int((value - low) * ((1 << bits) - 1) / (high - low))


def uint_to_float(raw: int, low: float, high: float, bits: int, *, centre: bool = False) -> float:
    """The value of `raw` (§4.2's decode); `centre`: the middle of the step a truncating
    encoder put the value in, half an LSB up, so the reading has no bias. Clamped to
    [low, high]: the top code's centre would lie half an LSB above the model's range."""
    value = (raw + (0.5 if centre else 0.0)) * (high - low) / ((1 << bits) - 1) + low
    return min(max(value, low), high)


def reply_id(motor_id: int) -> int:
    return motor_id + REPLY_ID_OFFSET


def special_frame(command: SpecialCommand) -> bytes:
    return b"\xff" * 7 + bytes([command])


def parse_special(data: bytes) -> SpecialCommand | None:
    """The special command in `data`, or None if it is not a special frame."""
    if len(data) == 8 and data[:7] == b"\xff" * 7:
        try:
            return SpecialCommand(data[7])
        except ValueError:
            return None
    return None


def refresh_frame(motor_id: int) -> bytes:
    """Ask a motor for one feedback frame without commanding it (works disabled, §7)."""
    return bytes([motor_id & 0xFF, motor_id >> 8, REGISTER_REFRESH, 0, 0, 0, 0, 0])


def parse_refresh(data: bytes) -> int | None:
    """The motor id a refresh request addresses, or None."""
    if len(data) == 8 and data[2] == REGISTER_REFRESH:
        return data[0] | (data[1] << 8)
    return None


def encode_mit(command: MitCommand, limits: MotorLimits) -> bytes:
    """Pack position, velocity, Kp, Kd, torque into 8 bytes, big-endian bit order (§4.1)."""
    p = float_to_uint(command.position_rad, -limits.p_max, limits.p_max, POSITION_BITS)
    v = float_to_uint(command.velocity_rad_s, -limits.v_max, limits.v_max, VELOCITY_BITS)
    kp = float_to_uint(command.kp, 0.0, KP_MAX, GAIN_BITS)
    kd = float_to_uint(command.kd, 0.0, KD_MAX, GAIN_BITS)
    t = float_to_uint(command.torque_nm, -limits.t_max, limits.t_max, TORQUE_BITS)
    return bytes([
        p >> 8, p & 0xFF,
        v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
        kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF,
    ])  # fmt: skip


def decode_mit(data: bytes, limits: MotorLimits) -> MitCommand:
    """Unpack an MIT command frame (what a motor, or the simulator, receives)."""
    if len(data) != 8:
        raise ValueError(f"MIT command frame must be 8 bytes, got {len(data)}")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(
        position_rad=uint_to_float(p, -limits.p_max, limits.p_max, POSITION_BITS),
        velocity_rad_s=uint_to_float(v, -limits.v_max, limits.v_max, VELOCITY_BITS),
        kp=uint_to_float(kp, 0.0, KP_MAX, GAIN_BITS),
        kd=uint_to_float(kd, 0.0, KD_MAX, GAIN_BITS),
        torque_nm=uint_to_float(t, -limits.t_max, limits.t_max, TORQUE_BITS),
    )


def encode_feedback(feedback: MotorFeedback, limits: MotorLimits) -> bytes:
    """Pack a feedback frame as a motor sends it (§6)."""
    p = float_to_uint(feedback.position_rad, -limits.p_max, limits.p_max, POSITION_BITS)
    v = float_to_uint(feedback.velocity_rad_s, -limits.v_max, limits.v_max, VELOCITY_BITS)
    t = float_to_uint(feedback.torque_nm, -limits.t_max, limits.t_max, TORQUE_BITS)
    return bytes([
        ((feedback.status & 0xF) << 4) | (feedback.motor_id & 0xF),
        p >> 8, p & 0xFF,
        v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF,
        int(min(max(feedback.mos_temp_c, 0), 255)),
        int(min(max(feedback.rotor_temp_c, 0), 255)),
    ])  # fmt: skip


def decode_feedback(data: bytes, limits: MotorLimits) -> MotorFeedback:
    """A motor's reply. Position, velocity and torque are read at the centre of their step:
    the motor truncates when it encodes them (§4.2's encode; the simulator's motors do), so
    §4.2's decode alone reads every value half an LSB low on average (0.19 mrad of every
    joint, the wrist cameras' extrinsics 0.2-0.3 px off). Whether a real DM motor's firmware
    truncates or rounds is unverified (docs/unverified.md)."""
    if len(data) != 8:
        raise ValueError(f"feedback frame must be 8 bytes, got {len(data)}")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return MotorFeedback(
        motor_id=data[0] & 0xF,
        status=data[0] >> 4,
        position_rad=uint_to_float(p, -limits.p_max, limits.p_max, POSITION_BITS, centre=True),
        velocity_rad_s=uint_to_float(v, -limits.v_max, limits.v_max, VELOCITY_BITS, centre=True),
        torque_nm=uint_to_float(t, -limits.t_max, limits.t_max, TORQUE_BITS, centre=True),
        mos_temp_c=float(data[6]),
        rotor_temp_c=float(data[7]),
    )


# --- The leader's teaching handle (an I2RT passive encoder board on the leader's bus, §10) ---

HANDLE_REQUEST_ID = 0x50E
HANDLE_REPORT_ID = 0x50F
HANDLE_BROADCAST = 0xFF
HANDLE_REQ_REPORT = 0x02
HANDLE_COUNTS_PER_TURN = 4096
HANDLE_TRIGGER_RANGE_RAD = 0.7


def handle_poll_frame() -> bytes:
    return bytes([HANDLE_BROADCAST, HANDLE_REQ_REPORT])


@dataclass(frozen=True, slots=True)
class HandleReport:
    device: int
    position_counts: int  # signed 16-bit
    velocity_counts: int  # signed 16-bit
    inputs: int  # digital inputs bitfield

    @property
    def trigger(self) -> float:
        """0 = released .. 1 = fully pulled."""
        radians = self.position_counts * 2 * 3.141592653589793 / HANDLE_COUNTS_PER_TURN
        return min(abs(radians), HANDLE_TRIGGER_RANGE_RAD) / HANDLE_TRIGGER_RANGE_RAD

    @property
    def top_button(self) -> bool:
        return bool(self.inputs & 0b01)

    @property
    def bottom_button(self) -> bool:
        # Bit 1 only: i2rt's x div 2 would leak higher bits into this button (§10).
        return bool(self.inputs & 0b10)


def encode_handle_report(report: HandleReport) -> bytes:
    return struct.pack(
        ">BhhB", report.device, report.position_counts, report.velocity_counts, report.inputs
    )


def decode_handle_report(data: bytes) -> HandleReport:
    if len(data) != 6:
        raise ValueError(f"handle report must be 6 bytes, got {len(data)}")
    device, position, velocity, inputs = struct.unpack(">BhhB", data)
    return HandleReport(device, position, velocity, inputs)


def trigger_to_counts(trigger: float) -> int:
    """Encoder counts for a trigger fraction (the simulator's side of HandleReport.trigger)."""
    radians = min(max(trigger, 0.0), 1.0) * HANDLE_TRIGGER_RANGE_RAD
    return round(radians * HANDLE_COUNTS_PER_TURN / (2 * 3.141592653589793))
