"""The line protocol between the topside and the robot: short ASCII lines with an XOR checksum.

Every message is one line, ``TYPE,field,field,...*HH\\n``: a one-letter type, comma-separated
fields, and after ``*`` the XOR of all the bytes before it as two upper-case hex digits
(NMEA's checksum). Numbers are integers in fixed point, so that a board without an FPU
parses and formats them with integer arithmetic; the scales are the ``*_SCALE`` constants.
docs/protocol.md describes every message; this module is its one implementation.

====  ===========  ==================================================================
type  direction    fields
====  ===========  ==================================================================
C     to robot     seq, f (0.01 Hz), x_br (0.1 mm), alpha (0.1 mrad)
H     both         n (the topside's counter; the robot echoes it back at once)
A     from robot   seq of the command just applied, robot time (ms)
E     from robot   seq (empty if unknown), error code (CHK, FMT, RANGE, STALE)
S     from robot   n, robot time (ms), seq of the command in force, mode, x, y (mm),
                   psi (0.1 mrad), u, v (0.1 mm/s), r (0.1 mrad/s); x, y, u, v may be empty
P     tracker      time (ms), x, y (mm): a position fix
====  ===========  ==================================================================
"""
from __future__ import annotations

import math
from dataclasses import dataclass

SEQ_MOD = 65536
"""Sequence numbers and heartbeat counters count modulo this."""
F_SCALE = 100        # f in 0.01 Hz
X_BR_SCALE = 10_000  # x_br in 0.1 mm
ANGLE_SCALE = 10_000  # alpha, psi in 0.1 mrad; r in 0.1 mrad/s
POS_SCALE = 1000     # x, y in mm
VEL_SCALE = 10_000   # u, v in 0.1 mm/s
TIME_SCALE_MS = 1000  # times in ms
MAX_LINE = 96
"""The longest line a receiver accepts (a state line is about 60 bytes, a command at most 28)."""
MODES = {"I": "idle", "R": "running", "F": "failsafe"}
"""A state's mode: I before the first command, R holding a command, F stopped by the robot's failsafe."""
ERROR_CODES = ("CHK", "FMT", "RANGE", "STALE")


class ProtocolError(ValueError):
    """A line that is not a valid message: bad checksum, unknown type, wrong fields."""

    def __init__(self, message: str, code: str = "FMT"):
        super().__init__(message)
        self.code = code


def checksum(body: bytes) -> str:
    """The XOR of the bytes of ``body`` as two upper-case hex digits."""
    x = 0
    for b in body:
        x ^= b
    return f"{x:02X}"


def frame(body: str) -> bytes:
    """``body`` as one line on the wire: ``body*HH\\n``."""
    raw = body.encode("ascii")
    return raw + b"*" + checksum(raw).encode("ascii") + b"\n"


def seq_next(seq: int) -> int:
    return (seq + 1) % SEQ_MOD


def seq_newer(a: int, b: int | None) -> bool:
    """True when sequence number ``a`` is later than ``b`` (serial-number arithmetic; any a is newer than None)."""
    if b is None:
        return True
    d = (a - b) % SEQ_MOD
    return 0 < d < SEQ_MOD // 2


def _fix(x: float, scale: int) -> str:
    return str(int(round(x * scale)))


def _opt(x: float | None, scale: int) -> str:
    return "" if x is None else _fix(x, scale)


@dataclass(frozen=True)
class Command:
    """The fin's input to hold from now on: a = (f [Hz], x_br [m], alpha [rad]), numbered by ``seq``."""

    seq: int
    f_hz: float
    x_br_m: float
    alpha_rad: float

    def encode(self) -> bytes:
        return frame(f"C,{self.seq},{_fix(self.f_hz, F_SCALE)},{_fix(self.x_br_m, X_BR_SCALE)},"
                     f"{_fix(self.alpha_rad, ANGLE_SCALE)}")

    @property
    def a(self) -> tuple[float, float, float]:
        return (self.f_hz, self.x_br_m, self.alpha_rad)

    @property
    def is_stop(self) -> bool:
        return self.f_hz == 0.0 and self.alpha_rad == 0.0


@dataclass(frozen=True)
class Heartbeat:
    """A keep-alive: the topside sends it when it has sent nothing for a while; the robot echoes it at once."""

    n: int

    def encode(self) -> bytes:
        return frame(f"H,{self.n}")


@dataclass(frozen=True)
class Ack:
    """The robot applied command ``seq`` at robot time ``t_s``."""

    seq: int
    t_s: float

    def encode(self) -> bytes:
        return frame(f"A,{self.seq},{_fix(self.t_s, TIME_SCALE_MS)}")


@dataclass(frozen=True)
class Error:
    """The robot rejected a line: ``code`` is CHK (checksum), FMT (format), RANGE (input out of range), STALE."""

    seq: int | None
    code: str

    def encode(self) -> bytes:
        return frame(f"E,{'' if self.seq is None else self.seq},{self.code}")


@dataclass(frozen=True)
class State:
    """The robot's state and sensors at robot time ``t_s``.

    ``ack`` is the seq of the command in force (None before the first), ``mode`` one of
    :data:`MODES`. Heading and yaw rate come from the IMU; the position is empty when a
    separate tracker gives it (:class:`Fix`), the body velocities when the robot does
    not measure them (the topside then estimates them).
    """

    n: int
    t_s: float
    ack: int | None
    mode: str
    x_m: float | None
    y_m: float | None
    psi_rad: float
    u_m_s: float | None
    v_m_s: float | None
    r_rad_s: float

    def encode(self) -> bytes:
        return frame(f"S,{self.n},{_fix(self.t_s, TIME_SCALE_MS)},{'' if self.ack is None else self.ack},"
                     f"{self.mode},{_opt(self.x_m, POS_SCALE)},{_opt(self.y_m, POS_SCALE)},"
                     f"{_fix(self.psi_rad, ANGLE_SCALE)},{_opt(self.u_m_s, VEL_SCALE)},"
                     f"{_opt(self.v_m_s, VEL_SCALE)},{_fix(self.r_rad_s, ANGLE_SCALE)}")

    @property
    def full(self) -> bool:
        """All six states present."""
        return None not in (self.x_m, self.y_m, self.u_m_s, self.v_m_s)


@dataclass(frozen=True)
class Fix:
    """A position fix (north, east in m) at time ``t_s``, from a camera tracker."""

    t_s: float
    x_m: float
    y_m: float

    def encode(self) -> bytes:
        return frame(f"P,{_fix(self.t_s, TIME_SCALE_MS)},{_fix(self.x_m, POS_SCALE)},{_fix(self.y_m, POS_SCALE)}")


Message = Command | Heartbeat | Ack | Error | State | Fix
_FIELDS = {"C": 4, "H": 1, "A": 2, "E": 2, "S": 10, "P": 3}


def _int(text: str, what: str, optional: bool = False) -> int | None:
    if text == "" and optional:
        return None
    if not (text.isdigit() or (text[:1] == "-" and text[1:].isdigit())):
        raise ProtocolError(f"{what}: expected an integer, got {text!r}")
    return int(text)


def _req(text: str, what: str) -> int:
    v = _int(text, what)
    assert v is not None
    return v


def _seq(text: str, what: str, optional: bool = False) -> int | None:
    v = _int(text, what, optional)
    if v is not None and not 0 <= v < SEQ_MOD:
        raise ProtocolError(f"{what}: expected 0..{SEQ_MOD - 1}, got {v}")
    return v


def _scaled(text: str, what: str, scale: int) -> float:
    return _req(text, what) / scale


def _scaled_opt(text: str, what: str, scale: int) -> float | None:
    v = _int(text, what, optional=True)
    return None if v is None else v / scale


def decode(line: bytes | str) -> Message:
    """The message on one line (with or without its newline); :class:`ProtocolError` if it is not one.

    The checksum is checked first (code CHK), then the type and the fields (FMT).
    """
    raw = line.encode("ascii", "replace") if isinstance(line, str) else bytes(line)
    raw = raw.rstrip(b"\r\n")
    if len(raw) > MAX_LINE:
        raise ProtocolError(f"line of {len(raw)} bytes, longer than {MAX_LINE}")
    body, star, cs = raw.rpartition(b"*")
    if not star or len(cs) != 2:
        raise ProtocolError("no checksum '*HH' at the end of the line", "CHK")
    if checksum(body) != cs.decode("ascii", "replace").upper():
        raise ProtocolError(f"checksum {cs.decode('ascii', 'replace')} does not match {checksum(body)}", "CHK")
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("not ASCII") from None
    kind, *fields = text.split(",")
    if kind not in _FIELDS:
        raise ProtocolError(f"unknown message type {kind!r}")
    if len(fields) != _FIELDS[kind]:
        raise ProtocolError(f"{kind}: expected {_FIELDS[kind]} fields, got {len(fields)}")
    if kind == "C":
        seq = _seq(fields[0], "C seq")
        assert seq is not None
        return Command(seq, _scaled(fields[1], "C f", F_SCALE), _scaled(fields[2], "C x_br", X_BR_SCALE),
                       _scaled(fields[3], "C alpha", ANGLE_SCALE))
    if kind == "H":
        n = _seq(fields[0], "H n")
        assert n is not None
        return Heartbeat(n)
    if kind == "A":
        seq = _seq(fields[0], "A seq")
        assert seq is not None
        return Ack(seq, _scaled(fields[1], "A t", TIME_SCALE_MS))
    if kind == "E":
        if fields[1] not in ERROR_CODES:
            raise ProtocolError(f"E: unknown error code {fields[1]!r}")
        return Error(_seq(fields[0], "E seq", optional=True), fields[1])
    if kind == "S":
        n = _seq(fields[0], "S n")
        assert n is not None
        if fields[3] not in MODES:
            raise ProtocolError(f"S: unknown mode {fields[3]!r}")
        return State(n, _scaled(fields[1], "S t", TIME_SCALE_MS), _seq(fields[2], "S ack", optional=True), fields[3],
                     _scaled_opt(fields[4], "S x", POS_SCALE), _scaled_opt(fields[5], "S y", POS_SCALE),
                     _scaled(fields[6], "S psi", ANGLE_SCALE), _scaled_opt(fields[7], "S u", VEL_SCALE),
                     _scaled_opt(fields[8], "S v", VEL_SCALE), _scaled(fields[9], "S r", ANGLE_SCALE))
    return Fix(_scaled(fields[0], "P t", TIME_SCALE_MS), _scaled(fields[1], "P x", POS_SCALE),
               _scaled(fields[2], "P y", POS_SCALE))


def quantised(cmd: Command) -> Command:
    """The command as the robot reads it: each input rounded to the wire's resolution."""
    return Command(cmd.seq, round(cmd.f_hz * F_SCALE) / F_SCALE, round(cmd.x_br_m * X_BR_SCALE) / X_BR_SCALE,
                   round(cmd.alpha_rad * ANGLE_SCALE) / ANGLE_SCALE)


def finite(*values: float | None) -> bool:
    return all(v is None or math.isfinite(v) for v in values)
