"""Framing and parsing as pure functions over bytes: no I/O anywhere in this file."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.rig.errors import ProtocolError
from toolkit.rig.framing import (
    JS_RAW_MAX,
    AdeptReply,
    FrameError,
    JoystickDecoder,
    LineFramer,
    encode_joystick_frame,
    format_adept_command,
    format_adept_reply,
    nmea_checksum,
    parse_adept_command,
    parse_adept_reply,
    parse_joystick_line,
    split_bh8_responses,
)

# ------------------------------------------------------------------ lines


def test_line_framer_keeps_partial_lines_until_completed():
    f = LineFramer(max_line=32)
    assert f.feed(b"1 OK 3.0") == []
    assert f.pending == 8
    assert f.feed(b"000\r\n2 OK\n3 O") == [b"1 OK 3.0000", b"2 OK"]
    assert f.feed(b"K\r\n") == [b"3 OK"]
    assert f.pending == 0


def test_line_framer_drops_and_counts_oversized_lines_then_resynchronises():
    f = LineFramer(max_line=10)
    # over-long without a terminator yet: dropped as it grows, then the rest up to '\n'
    assert f.feed(b"x" * 25) == []
    assert f.pending == 0
    assert f.feed(b"yyyy\nshort\n") == [b"short"]
    assert f.oversized == 1
    # over-long inside one chunk
    assert f.feed(b"z" * 11 + b"\nok\n") == [b"ok"]
    assert f.oversized == 2


def test_line_framer_accepts_exactly_max_line_with_crlf():
    f = LineFramer(max_line=5)
    assert f.feed(b"abcde\r\n") == [b"abcde"]
    assert f.feed(b"abcdef\r\n") == []
    assert f.oversized == 1


@given(st.lists(st.binary(max_size=20).map(lambda b: b.replace(b"\n", b"")), max_size=20),
       st.lists(st.integers(1, 15), min_size=1, max_size=40))
def test_line_framer_any_chunking_gives_the_same_lines(lines, cuts):
    data = b"".join(line + b"\n" for line in lines)
    f = LineFramer(max_line=64)
    out, i, k = [], 0, 0
    while i < len(data):
        n = cuts[k % len(cuts)]
        out += f.feed(data[i:i + n])
        i, k = i + n, k + 1
    expected = [line[:-1] if line.endswith(b"\r") else line for line in lines]
    assert out == expected


@given(st.binary(max_size=2000))
def test_line_framer_never_raises_and_bounds_memory(data):
    f = LineFramer(max_line=16)
    for line in f.feed(data):
        assert len(line) <= 16
    assert f.pending <= 17


# ------------------------------------------------------------------ joystick frames


def test_joystick_frame_round_trip_and_checksum_value():
    # Known values, not the function under test: the XOR of the body's bytes worked out by
    # hand (an additive checksum would give B1 for this body).
    line = encode_joystick_frame(7, 512, 1000)
    assert line == b"$JS,7,512,1000*35\r\n"
    frame = parse_joystick_line(line.rstrip(b"\r\n"))
    assert (frame.seq, frame.raw) == (7, (512, 1000))
    assert not frame.at_rail


@pytest.mark.parametrize("body, checksum", [
    # NMEA 0183 sentences with their published checksums (the same XOR as the joystick's)
    (b"GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,", 0x76),
    (b"GPGLL,4916.45,N,12311.12,W,225444,A", 0x31),
    (b"", 0x00),
])
def test_checksum_known_values(body, checksum):
    assert nmea_checksum(body) == checksum


@pytest.mark.parametrize("raw, rail", [((0, 500), True), ((500, JS_RAW_MAX), True), ((1, 1022), False)])
def test_joystick_frame_rail_detection(raw, rail):
    assert parse_joystick_line(encode_joystick_frame(1, *raw).strip()).at_rail is rail


@pytest.mark.parametrize(
    "line, reason",
    [
        (b"hello", "no_frame"),
        (encode_joystick_frame(1, 2, 3, corrupt=True).strip(), "checksum"),
        (b"$JS,1,2,3", "malformed"),
        (b"$JS,1,2*" + b"%02X" % nmea_checksum(b"JS,1,2"), "malformed"),
        (b"$JS,1,x,3*" + b"%02X" % nmea_checksum(b"JS,1,x,3"), "malformed"),
        (b"$JS,1,2,3*ZZ", "malformed"),
        (b"$JS,1,2000,3*" + b"%02X" % nmea_checksum(b"JS,1,2000,3"), "range"),
    ],
)
def test_joystick_bad_lines_raise_frame_error_with_reason(line, reason):
    with pytest.raises(FrameError) as info:
        parse_joystick_line(line)
    assert info.value.reason == reason
    assert isinstance(info.value, ProtocolError)


def test_joystick_garbage_before_a_frame_on_the_same_line_is_skipped():
    frame = parse_joystick_line(b"\x00\xff#noise" + encode_joystick_frame(3, 10, 20).strip())
    assert frame.raw == (10, 20)


def test_decoder_counts_every_kind_of_bad_input_and_keeps_good_frames():
    d = JoystickDecoder(max_line=64)
    stream = (b"noise line\r\n" + encode_joystick_frame(1, 100, 200, corrupt=True)
              + b"#" * 200 + b"\r\n" + b"$JS,2,1,1*00\r\n" + encode_joystick_frame(3, 300, 400))
    half = len(stream) // 2
    frames = d.feed(stream[:half]) + d.feed(stream[half:])
    assert [(f.seq, f.raw) for f in frames] == [(3, (300, 400))]
    assert d.stats.garbage_lines == 1
    assert d.stats.checksum_errors == 2  # the corrupt frame and the '*00' one
    assert d.stats.oversized == 1
    assert d.stats.frames == 1


garbage = st.binary(max_size=20).map(lambda b: b.replace(b"$", b"").replace(b"\n", b""))
frame_values = st.tuples(st.integers(0, 65535), st.integers(0, JS_RAW_MAX), st.integers(0, JS_RAW_MAX))


@settings(max_examples=150)
@given(st.lists(st.tuples(frame_values, garbage, st.booleans(), st.booleans()), max_size=25),
       st.lists(st.integers(1, 40), min_size=1, max_size=10))
def test_decoder_resynchronises_after_garbage_and_bad_checksums(items, cuts):
    """Any garbage, any corrupt frames, any chunking: exactly the good frames come out."""
    data = bytearray()
    expected = []
    for (seq, x, y), junk, corrupt, junk_own_line in items:
        data += junk + (b"\n" if junk_own_line else b"")
        data += encode_joystick_frame(seq, x, y, corrupt=corrupt)
        if not corrupt:
            expected.append((seq, (x, y)))
    d = JoystickDecoder(max_line=64)
    out, i, k = [], 0, 0
    while i < len(data):
        n = cuts[k % len(cuts)]
        out += d.feed(bytes(data[i:i + n]))
        i, k = i + n, k + 1
    assert [(f.seq, f.raw) for f in out] == expected
    assert d.stats.checksum_errors == sum(1 for it in items if it[2])


@given(st.binary(max_size=3000))
def test_decoder_never_raises_on_arbitrary_bytes(data):
    d = JoystickDecoder()
    for f in d.feed(data):
        assert 0 <= f.raw[0] <= JS_RAW_MAX and 0 <= f.raw[1] <= JS_RAW_MAX


# ------------------------------------------------------------------ Adept lines


def test_adept_command_round_trip():
    line = format_adept_command(12, "MOVE", 350.0, -1.25, 100.5, 30.0, 20.0)
    assert line == b"12 MOVE 350.0000 -1.2500 100.5000 30.0000 20.0000\r\n"
    cmd = parse_adept_command(line.strip())
    assert (cmd.seq, cmd.verb, cmd.args) == (12, "MOVE", (350.0, -1.25, 100.5, 30.0, 20.0))


def test_adept_reply_round_trip_ok_and_error():
    ok = parse_adept_reply(format_adept_reply(5, True, (1.0, 2.0, 3.0, 4.0)).strip())
    assert ok.ok and ok.seq == 5 and tuple(map(float, ok.fields)) == (1.0, 2.0, 3.0, 4.0)
    err = parse_adept_reply(format_adept_reply(6, False, code=10, message="radius 700 mm outside").strip())
    assert (err.ok, err.seq, err.code, err.message) == (False, 6, 10, "radius 700 mm outside")


@pytest.mark.parametrize("line, detail", [
    (b"", "expected '<seq> OK|ERR ...'"), (b"OK", "expected '<seq> OK|ERR ...', got 'OK'"),
    (b"x OK", "sequence 'x' is not an integer"), (b"3 MAYBE", "reply kind 'MAYBE' is neither OK nor ERR"),
    (b"3 ERR", "ERR reply without a code"), (b"3 ERR x text", "error code 'x' is not an integer"),
])
def test_adept_reply_rejects_malformed_lines(line, detail):
    with pytest.raises(FrameError) as info:
        parse_adept_reply(line)
    assert info.value.reason == "malformed" and detail in str(info.value)


@pytest.mark.parametrize("line, reason", [(b"1 JUMP 1", "verb"), (b"x MOVE", "malformed"),
                                          (b"1 MOVE a b", "malformed"), (b"1", "malformed")])
def test_adept_command_rejects_malformed_lines(line, reason):
    with pytest.raises(FrameError) as info:
        parse_adept_command(line)
    assert info.value.reason == reason


def test_adept_format_refuses_unknown_verbs():
    with pytest.raises(ValueError, match="unknown Adept verb"):
        format_adept_command(1, "JUMP")


# ------------------------------------------------------------------ BH8 prompt


def test_bh8_responses_split_at_prompts_and_keep_the_tail():
    texts, rest = split_bh8_responses(b"\r\nBarrett BH8\r\n=> 1FGET P\r\n4000\r\n=> ERR 5 x\r\n=> 12")
    assert texts == ["Barrett BH8", "1FGET P\n\n4000", "ERR 5 x"]
    assert rest == b"12"


# ------------------------------------------------------------------ from the mutation run (docs/mutation.md)


def test_joystick_frame_known_values_upper_case_hex_wrap_and_corruption():
    # XORs worked out by hand: "JS,8,100,200" -> 0x0E (a letter: the hex must be upper case),
    # "JS,0,5,5" -> 0x05; the corrupt frame is the true checksum XOR 0x5A (0x35 -> 0x6F).
    assert encode_joystick_frame(8, 100, 200) == b"$JS,8,100,200*0E\r\n"
    assert encode_joystick_frame(65536, 5, 5) == b"$JS,0,5,5*05\r\n"  # the counter wraps at 2**16
    assert encode_joystick_frame(65535, 5, 5).startswith(b"$JS,65535,5,5*")
    assert encode_joystick_frame(7, 512, 1000, corrupt=True) == b"$JS,7,512,1000*6F\r\n"


def test_joystick_line_keeps_its_carriage_return_and_the_last_frame_wins():
    assert parse_joystick_line(b"$JS,8,100,200*0E\r").raw == (100, 200)  # '\r' before the '\n' cut
    # a cut-off frame before a whole one on the same line: the whole (last) one is parsed
    assert parse_joystick_line(b"$JS,9,1" + b"$JS,8,100,200*0E").seq == 8


@pytest.mark.parametrize("line, reason", [
    (b"$JS,0,5,5*5", "malformed"),  # one hex digit, although 0x5 is the right checksum
    (b"$JS,0,5,5*005", "malformed"),  # three digits
    (b"$JS,8,100,200*0E ", "malformed"),  # anything after the two digits
    (b"$JS,1*2,3*00", "checksum"),  # the checksum is the text after the last '*'
])
def test_joystick_checksum_field_is_exactly_two_hex_digits_at_the_end(line, reason):
    with pytest.raises(FrameError) as info:
        parse_joystick_line(line)
    assert info.value.reason == reason


def test_joystick_error_messages_quote_the_line():
    with pytest.raises(FrameError, match=r"no_frame: no '\$JS,' in b'hello'"):
        parse_joystick_line(b"hello")


def test_decoder_counts_accumulate_over_lines_and_feeds():
    d = JoystickDecoder()
    good = encode_joystick_frame(1, 10, 20) + encode_joystick_frame(2, 10, 20)
    bad = b"noise\r\n" * 2 + b"$JS,1,2\r\n" * 3
    assert len(d.feed(good + bad)) == 2
    assert len(d.feed(good)) == 2
    assert (d.stats.frames, d.stats.garbage_lines, d.stats.malformed, d.stats.checksum_errors) == (4, 2, 3, 0)
    assert d.stats.rejected == 5


def test_non_ascii_bytes_are_a_frame_error_not_a_decode_error():
    # the protocols are ASCII: every other byte (even of valid UTF-8, "\xc3\xa9" = e-acute)
    # becomes U+FFFD, so a line is rejected by what it says
    with pytest.raises(FrameError) as info:
        parse_adept_command(b"1 MOVE \xff")
    assert info.value.reason == "malformed"
    with pytest.raises(FrameError, match="non-numeric"):  # float() reads Arabic-Indic digits: ASCII only
        parse_adept_command("1 MOVE \u0661".encode())
    assert parse_adept_reply(b"4 OK \xc3\xa9").fields == ("\ufffd\ufffd",)
    assert split_bh8_responses(b"\xc3\xa9t\xff=> ") == (["\ufffd\ufffdt\ufffd"], b"")


@pytest.mark.parametrize("line, detail", [
    (b"1", "expected '<seq> <VERB> ...', got b'1'"), (b"1 JUMP 1", "unknown verb 'JUMP'"),
    (b"1 MOVE a b", "non-numeric argument in b'1 MOVE a b'"),
])
def test_adept_command_errors_name_what_is_wrong(line, detail):
    with pytest.raises(FrameError) as info:
        parse_adept_command(line)
    assert detail in str(info.value)


@pytest.mark.parametrize("line, message", [
    (b"$JS,1,2,3", "malformed: missing '*HH' checksum in b'JS,1,2,3'"),
    (b"$JS,1,2,3*ZZ", "malformed: checksum b'ZZ' is not hex"),
    (b"$JS,1,2,3*00", "checksum: checksum b'00' does not match b'JS,1,2,3'"),
    (b"$JS,1,2*" + b"%02X" % nmea_checksum(b"JS,1,2"), "malformed: expected 3 fields, got 2 in b'JS,1,2'"),
    (b"$JS,1,x,3*" + b"%02X" % nmea_checksum(b"JS,1,x,3"), "malformed: non-integer field in b'JS,1,x,3'"),
    (b"$JS,65536,1,1*" + b"%02X" % nmea_checksum(b"JS,65536,1,1"), "range: field out of range in b'JS,65536,1,1'"),
])
def test_joystick_errors_say_what_is_wrong(line, message):
    with pytest.raises(FrameError) as info:
        parse_joystick_line(line)
    assert str(info.value) == message


def test_adept_error_reply_defaults_and_non_ascii_message():
    assert format_adept_reply(3, False) == b"3 ERR 0\r\n"
    assert format_adept_reply(6, False, code=1, message="caf\u00e9") == b"6 ERR 1 caf?\r\n"
    assert parse_adept_reply(b"3 ERR 5") == AdeptReply(3, False, code=5, message="")


def test_line_framer_holds_a_full_line_whose_newline_is_late_and_counts_each_oversized_tail():
    f = LineFramer(max_line=5)
    assert f.feed(b"abcde\r") == [] and f.pending == 6  # max_line bytes and the '\r': kept
    assert f.feed(b"\n") == [b"abcde"]
    for _ in range(2):  # two over-long tails, each dropped and counted once
        assert f.feed(b"x" * 7) == [] and f.pending == 0
        assert f.feed(b"\n") == []
    assert f.oversized == 2
