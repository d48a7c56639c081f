"""Message framing and parsing: pure functions (and small decoders) over bytes, no I/O.

Three wire formats live here:

* **Lines** (Adept V+ protocol, joystick): ASCII records ended by ``\\n`` (a ``\\r`` before it
  is dropped). :class:`LineFramer` splits a byte stream into lines, discards oversized lines
  up to the next terminator and counts them.
* **Joystick frames**: ``$JS,<seq>,<raw_x>,<raw_y>*HH\\r\\n`` with ``HH`` the XOR of the bytes
  between ``$`` and ``*`` in two upper-case hex digits (NMEA style). :class:`JoystickDecoder`
  resynchronises on ``$JS,`` after garbage, counts bad checksums and never raises.
* **Adept replies and commands**: ``<seq> OK <fields...>`` / ``<seq> ERR <code> <text>``;
  see ``docs/adept-protocol.md``.
* **Barrett BH8 responses**: text ended by the prompt ``"=> "`` (:func:`split_bh8_responses`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .errors import ProtocolError

LINE_END = b"\n"
DEFAULT_MAX_LINE = 256


class FrameError(ProtocolError):
    """One record that does not parse; ``reason`` is a short machine-readable tag."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


# ---------------------------------------------------------------------------------------
# Lines
# ---------------------------------------------------------------------------------------


@dataclass
class LineFramer:
    """Split a byte stream into lines of at most ``max_line`` bytes.

    Feed it chunks as they arrive; it returns the complete lines (without ``\\r\\n``) and keeps
    the partial tail. A line longer than ``max_line`` is dropped up to its terminator and
    counted in ``oversized`` (so a stream without terminators cannot grow memory).

    Parameters
    ----------
    max_line : int
        Largest accepted line length in bytes, terminator excluded.
    """

    max_line: int = DEFAULT_MAX_LINE
    oversized: int = 0
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _discarding: bool = field(default=False, repr=False)

    def feed(self, data: bytes) -> list[bytes]:
        """Append ``data``; return the lines it completes, in order."""
        out: list[bytes] = []
        start = 0
        while True:
            end = data.find(LINE_END, start)
            if end < 0:
                self._append(data[start:])
                return out
            chunk = data[start:end]
            if self._discarding:
                self._discarding = False
            elif len(self._buf) + len(chunk) > self.max_line + 1:  # +1: a '\r' may follow
                self.oversized += 1
            else:
                line = bytes(self._buf) + chunk
                if line.endswith(b"\r"):
                    line = line[:-1]
                if len(line) > self.max_line:
                    self.oversized += 1
                else:
                    out.append(line)
            self._buf.clear()
            start = end + 1

    def _append(self, tail: bytes) -> None:
        if self._discarding:
            return
        if len(self._buf) + len(tail) > self.max_line + 1:
            self.oversized += 1
            self._buf.clear()
            self._discarding = True
        else:
            self._buf += tail

    @property
    def pending(self) -> int:
        """Bytes of an incomplete line held back."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial line (after a reconnect or an input flush)."""
        self._buf.clear()
        self._discarding = False


# ---------------------------------------------------------------------------------------
# Joystick frames
# ---------------------------------------------------------------------------------------

JS_START = b"$JS,"
JS_RAW_MAX = 1023  # 10-bit converter: raw counts are 0..1023


def nmea_checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the text between ``$`` and ``*``)."""
    c = 0
    for b in body:
        c ^= b
    return c


@dataclass(frozen=True)
class JoystickFrame:
    """One joystick sample as sent by the sensor's converter board.

    Attributes
    ----------
    seq : int
        Sample counter, 0..65535, wrapping.
    raw : tuple[int, int]
        Converter counts of the two axes, ``0..JS_RAW_MAX``.
    """

    seq: int
    raw: tuple[int, int]

    @property
    def at_rail(self) -> bool:
        """Whether an axis sits at the converter's end (0 or ``JS_RAW_MAX``): saturated."""
        return any(v <= 0 or v >= JS_RAW_MAX for v in self.raw)


def encode_joystick_frame(seq: int, raw_x: int, raw_y: int, corrupt: bool = False) -> bytes:
    """Bytes of one frame; ``corrupt=True`` writes a wrong checksum (for fault injection)."""
    body = b"JS,%d,%d,%d" % (seq % 65536, raw_x, raw_y)
    c = nmea_checksum(body) ^ (0x5A if corrupt else 0)
    return b"$" + body + b"*%02X\r\n" % c


def parse_joystick_line(line: bytes) -> JoystickFrame:
    """Parse one line holding a frame, possibly preceded by garbage.

    Raises
    ------
    FrameError
        ``reason`` is ``"no_frame"``, ``"malformed"``, ``"checksum"`` or ``"range"``.
    """
    i = line.rfind(JS_START)
    if i < 0:
        raise FrameError("no_frame", f"no '$JS,' in {line[:40]!r}")
    rec = line[i + 1 :].rstrip(b"\r")
    star = rec.rfind(b"*")
    if star < 0 or len(rec) - star != 3:
        raise FrameError("malformed", f"missing '*HH' checksum in {rec[:40]!r}")
    body, hexsum = rec[:star], rec[star + 1 :]
    try:
        expected = int(hexsum, 16)
    except ValueError:
        raise FrameError("malformed", f"checksum {hexsum!r} is not hex") from None
    if nmea_checksum(body) != expected:
        raise FrameError("checksum", f"checksum {hexsum!r} does not match {body[:40]!r}")
    parts = body.split(b",")
    if len(parts) != 4:
        raise FrameError("malformed", f"expected 3 fields, got {len(parts) - 1} in {body!r}")
    try:
        seq, x, y = (int(p) for p in parts[1:])
    except ValueError:
        raise FrameError("malformed", f"non-integer field in {body!r}") from None
    if not (0 <= seq < 65536 and 0 <= x <= JS_RAW_MAX and 0 <= y <= JS_RAW_MAX):
        raise FrameError("range", f"field out of range in {body!r}")
    return JoystickFrame(seq, (x, y))


@dataclass
class DecoderStats:
    """Counters of a :class:`JoystickDecoder`: what arrived and what was thrown away."""

    frames: int = 0
    checksum_errors: int = 0
    malformed: int = 0
    garbage_lines: int = 0
    oversized: int = 0

    @property
    def rejected(self) -> int:
        return self.checksum_errors + self.malformed + self.garbage_lines + self.oversized

    def count(self, exc: FrameError) -> None:
        """Count one rejected line by its :attr:`FrameError.reason`."""
        if exc.reason == "checksum":
            self.checksum_errors += 1
        elif exc.reason == "no_frame":
            self.garbage_lines += 1
        else:
            self.malformed += 1


class JoystickDecoder:
    """Stateful, exception-free joystick frame decoder over a byte stream.

    ``feed(chunk)`` returns the valid frames completed by ``chunk``; everything else is
    counted in :attr:`stats` and skipped, so the decoder resynchronises on the next frame.
    """

    def __init__(self, max_line: int = 64) -> None:
        self._lines = LineFramer(max_line=max_line)
        self.stats = DecoderStats()

    def feed(self, data: bytes) -> list[JoystickFrame]:
        frames = []
        for line in self._lines.feed(data):
            if not line.strip():
                continue
            try:
                frames.append(parse_joystick_line(line))
            except FrameError as exc:
                self.stats.count(exc)
        self.stats.oversized = self._lines.oversized
        self.stats.frames += len(frames)
        return frames

    def reset(self) -> None:
        """Drop a partial frame (call after flushing the input)."""
        self._lines.reset()


# ---------------------------------------------------------------------------------------
# Adept V+ line protocol (docs/adept-protocol.md)
# ---------------------------------------------------------------------------------------

ADEPT_VERBS = ("HELLO", "STATUS", "WHERE", "MOVE", "STOP", "RESET", "BEAT", "WATCHDOG")


@dataclass(frozen=True)
class AdeptCommand:
    """A parsed host command: ``<seq> <VERB> [args...]``."""

    seq: int
    verb: str
    args: tuple[float, ...] = ()


@dataclass(frozen=True)
class AdeptReply:
    """A parsed controller reply.

    ``ok`` replies carry ``fields`` (strings); error replies carry ``code`` and ``message``.
    """

    seq: int
    ok: bool
    fields: tuple[str, ...] = ()
    code: int = 0
    message: str = ""


def _fmt(v: float) -> bytes:
    return b"%.4f" % v


def format_adept_command(seq: int, verb: str, *args: float) -> bytes:
    """``<seq> <VERB> <args>\\r\\n``; numbers with 4 decimals (0.1 micrometre, 1e-4 degree)."""
    if verb not in ADEPT_VERBS:
        raise ValueError(f"unknown Adept verb {verb!r}; expected one of {ADEPT_VERBS}")
    parts = [b"%d" % seq, verb.encode()] + [_fmt(float(a)) for a in args]
    return b" ".join(parts) + b"\r\n"


def _sequence(parts: list[str], form: str, shown: bytes | str) -> int:
    """The sequence number leading an Adept line split into ``parts`` (at least two, as in
    ``form``); ``shown`` is what a :class:`FrameError` quotes of the line."""
    if len(parts) < 2:
        raise FrameError("malformed", f"expected '{form}', got {shown!r}")
    try:
        return int(parts[0])
    except ValueError:
        raise FrameError("malformed", f"sequence {parts[0]!r} is not an integer") from None


def parse_adept_command(line: bytes) -> AdeptCommand:
    """Controller side: parse one command line. Raises :class:`FrameError`."""
    parts = line.decode("ascii", errors="replace").split()
    seq = _sequence(parts, "<seq> <VERB> ...", line[:60])
    verb = parts[1].upper()
    if verb not in ADEPT_VERBS:
        raise FrameError("verb", f"unknown verb {verb!r}")
    try:
        args = tuple(float(a) for a in parts[2:])
    except ValueError:
        raise FrameError("malformed", f"non-numeric argument in {line[:60]!r}") from None
    return AdeptCommand(seq, verb, args)


def format_adept_reply(seq: int, ok: bool, fields: tuple = (), code: int = 0, message: str = "") -> bytes:
    """Controller side: ``<seq> OK <fields>`` or ``<seq> ERR <code> <message>``."""
    if ok:
        body = " ".join([str(seq), "OK", *(f if isinstance(f, str) else f"{f:.4f}" for f in fields)])
    else:
        body = f"{seq} ERR {int(code)} {message}".rstrip()
    return body.encode("ascii", errors="replace") + b"\r\n"


def parse_adept_reply(line: bytes) -> AdeptReply:
    """Host side: parse one reply line. Raises :class:`FrameError`."""
    text = line.decode("ascii", errors="replace").strip()
    parts = text.split()
    seq = _sequence(parts, "<seq> OK|ERR ...", text[:60])
    kind = parts[1]
    if kind == "OK":
        return AdeptReply(seq, True, tuple(parts[2:]))
    if kind == "ERR":
        if len(parts) < 3:
            raise FrameError("malformed", f"ERR reply without a code: {text[:60]!r}")
        try:
            code = int(parts[2])
        except ValueError:
            raise FrameError("malformed", f"error code {parts[2]!r} is not an integer") from None
        return AdeptReply(seq, False, code=code, message=" ".join(parts[3:]))
    raise FrameError("malformed", f"reply kind {kind!r} is neither OK nor ERR")


# ---------------------------------------------------------------------------------------
# Barrett BH8 supervisory mode
# ---------------------------------------------------------------------------------------

BH8_PROMPT = b"=> "


def split_bh8_responses(buffer: bytes) -> tuple[list[str], bytes]:
    """Split BH8 output at each prompt ``"=> "``.

    Returns the text before each prompt (``\\r``/``\\n`` normalised, stripped) and the
    unterminated rest, which the caller keeps for the next read.
    """
    parts = buffer.split(BH8_PROMPT)
    rest = parts.pop()
    texts = [p.replace(b"\r", b"\n").decode("ascii", errors="replace").strip() for p in parts]
    return texts, rest
