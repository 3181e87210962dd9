"""The frame codec: round trips, every rejection reason, and no byte string crashes it."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dataclasses import replace

from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec, CounterCheck, data_id
from ptdamp.drivers.frame import Frame
from ptdamp.service.control.latches import Latch
from ptdamp.drivers.messages import (ActuatorFeedbackOut, ActuatorReport,
                                     CommandSample, DemandSample, EncoderSample, Reason, Rejection, StatusOut,
                                     TorqueOut, TraceCommandsOut, TraceInputOut, TraceTickOut, TraceTimingOut,
                                     TraceWeightsOut, Trigger)
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc


def at(frame: Frame, t: float, **changes) -> Frame:
    """`frame` as received at t (with any other field changed)."""
    return replace(frame, timestamp=t, **changes)


@pytest.fixture
def pair():
    """The controller's codec and the rig's: each decodes what the other encodes."""
    return Codec(CONTROLLER_RX, CONTROLLER_TX), Codec(RIG_RX, RIG_TX)


def test_round_trip_of_the_frames_each_side_consumes(pair):
    ctrl, rig = pair
    cases = [("BodyEncoder", {"Position": -0.01999}, EncoderSample(1.0, -0.01999)),
             ("CrankTrigger", {"CrankAngle": 540.0, "EngineSpeed": 812.5, "LatchDelay": 0.0021, "Event": 77},
              Trigger(1.0, 540.0, 812.5, 0.0021, 77)),
             ("DriverDemand", {"Force": 2.345}, DemandSample(1.0, 2.345))]
    for name, signals, expected in cases:
        got = ctrl.decode(at(rig.encode(name, signals), 1.0))
        assert type(got) is type(expected)
        for f in expected.__dataclass_fields__:
            assert getattr(got, f) == pytest.approx(getattr(expected, f), abs=1e-9)
    got = rig.decode(at(ctrl.encode("TorqueCommand", {"Torque": -12.346, "Mode": 2, "Event": 200}), 2.0))
    assert got == CommandSample(2.0, pytest.approx(-12.346), 2, 200)


def test_round_trip_of_status_and_every_trace_page(pair):
    ctrl, rig = pair
    frames = [("ControllerStatus", {"Mode": 1, "Faults": 5, "RejectedCrc": 3, "RejectedCounter": 4,
                                    "RejectedOther": 250, "MissedDeadlines": 9}),
              ("ControllerTrace", {"Page": 0, "UK": 1.5, "UK1": -2.25, "UTStar": 0.75}),
              ("ControllerTrace", {"Page": 1, "TStar": 0.01234, "R": -0.019876}),
              ("ControllerTrace", {"Page": 2, "W1": 0.2, "W2": 0.8, "W3": 0.0, "W4": 0.4, "W5": 0.0, "W6": 1.0}),
              ("ControllerTrace", {"Page": 3, "TickTime": 4_000_000_000, "Hold": 0.03751})]
    for name, signals in frames:
        frame = ctrl.encode(name, signals)
        assert check_profile2_crc(frame.data, data_id(frame.arbitration_id))
        got_name, got = rig.decode_any(frame)
        assert got_name == name
        for k, v in signals.items():
            assert got[k] == pytest.approx(v, abs=0.0021)


def test_typed_messages_carry_their_values_to_the_wire(pair):
    """The daemon hands the codec values only; each typed message lands on its DBC signals, and a
    listener decodes it back to the typed message (as the wire carries it)."""
    ctrl, rig = pair
    got = rig.decode(at(ctrl.pack(TorqueOut(-12.346, 2, 200)), 2.0))
    assert got == CommandSample(2.0, pytest.approx(-12.346), 2, 200)
    listener = Codec(consume=("status", "trace"), produce=())
    tick_time = 4295.0 + 1.25e-3  # s; the page carries microseconds modulo 2^32
    cases = [  # (sent, its signals, what comes back)
        (StatusOut(1, 5 | 16, 259, 4, 250, 300),
         {"Mode": 1, "Faults": 21, "RejectedCrc": 3, "RejectedCounter": 4, "RejectedOther": 250, "MissedDeadlines": 44},
         StatusOut(1, 21, 3, 4, 250, 44)),  # running counts go out modulo 256
        (TraceCommandsOut(1.5, -2.25, 0.75), {"Page": 0, "UK": 1.5, "UK1": -2.25, "UTStar": 0.75}, None),
        (TraceTimingOut(0.01234, -0.019876), {"Page": 1, "TStar": 0.01234, "R": -0.019876}, None),
        (TraceWeightsOut((0.2, 0.8, 0.0, 0.4, 0.0, 1.0)),
         {"Page": 2, "W1": 0.2, "W2": 0.8, "W3": 0.0, "W4": 0.4, "W5": 0.0, "W6": 1.0}, None),
        (TraceTickOut(tick_time, 0.03751), {"Page": 3, "TickTime": 4295001250 - 2**32, "Hold": 0.03751},
         TraceTickOut((4295001250 - 2**32) * 1e-6, 0.03751)),
        (TraceInputOut(2**32 + 7, 0.0012345), {"Page": 4, "TakenIn": 7, "AnswerDelay": 0.00123, "Sent": 1},
         TraceInputOut(7, pytest.approx(0.00123, abs=1e-12))),  # modulo 2^32; 10 us steps
        (TraceInputOut(12, None), {"Page": 4, "TakenIn": 12, "AnswerDelay": 0.0, "Sent": 0}, None),  # a tick
        (TraceCommandsOut(500.0, -500.0, 0.0), {"Page": 0, "UK": 65.0, "UK1": -65.0, "UTStar": 0.0},
         TraceCommandsOut(65.0, -65.0, 0.0)),  # a diagnostic is pinned to the DBC's range
    ]
    for message, signals, back in cases:
        frame = ctrl.pack(message)
        name, got = rig.decode_any(frame)
        assert name == ("ControllerStatus" if isinstance(message, StatusOut) else "ControllerTrace")
        assert {k: got[k] for k in signals} == pytest.approx(signals, abs=0.0021), message
        typed = listener.decode(frame)
        assert type(typed) is type(message)
        expected = back or message
        for f in expected.__dataclass_fields__:
            assert getattr(typed, f) == pytest.approx(getattr(expected, f), abs=0.0021), (message, f)
    with pytest.raises(ValueError, match="outside the DBC range"):
        ctrl.pack(TorqueOut(100.0, 1, 0))  # a command is never pinned


def test_counter_runs_0_to_15_and_wraps(pair):
    ctrl, _ = pair
    counters = [ctrl.encode("TorqueCommand", {"Torque": 0.0, "Mode": 1, "Event": 0}).data[1] & 0x0F for _ in range(34)]
    assert counters[:17] == list(range(16)) + [0]


def _encoder_frame(rig, position=-0.02):
    return rig.encode("BodyEncoder", {"Position": position})


def test_every_rejection_reason(pair):
    ctrl, rig = pair
    good = _encoder_frame(rig)
    fid = good.arbitration_id
    assert isinstance(ctrl.decode(good), EncoderSample)
    bad_crc = bytearray(_encoder_frame(rig).data)
    bad_crc[3] ^= 0x01  # one bit of the position flipped in transit
    assert ctrl.decode(Frame(fid, bytes(bad_crc))).reason is Reason.CRC
    short = _encoder_frame(rig)
    assert ctrl.decode(at(short, 0.0, data=short.data[:7])).reason is Reason.LENGTH
    # a repeated frame (the same counter twice) is stale
    frame = _encoder_frame(rig)
    assert isinstance(ctrl.decode(frame), EncoderSample)
    assert ctrl.decode(frame).reason is Reason.COUNTER
    # out of range: the DBC allows [-1, 1] m; a frame saying 5 m (500000 counts), CRC intact
    far = bytearray(8)
    far[1] = 0x03
    far[2:6] = (500000).to_bytes(4, "little", signed=True)
    far = bytes(apply_profile2_crc(bytes(far), data_id(fid)))
    fresh = Codec(CONTROLLER_RX, CONTROLLER_TX)
    got = fresh.decode(Frame(fid, far))
    assert got.reason is Reason.RANGE and "Position" in got.detail
    assert ctrl.rejected == {Reason.CRC: 1, Reason.LENGTH: 1, Reason.COUNTER: 1}
    assert fresh.rejected == {Reason.RANGE: 1}


def test_non_finite_values_are_never_sent(pair):
    ctrl, _ = pair
    with pytest.raises(ValueError, match="not finite"):
        ctrl.encode("TorqueCommand", {"Torque": math.nan, "Mode": 1, "Event": 0})


def test_saturating_encode_pins_diagnostics_to_the_dbc_range(pair):
    ctrl, rig = pair
    frame = ctrl.encode("ControllerTrace", {"Page": 0, "UK": 500.0, "UK1": -500.0, "UTStar": 1.0}, saturate=True)
    got = rig.decode_any(frame)[1]
    assert got["UK"] == pytest.approx(65.0, abs=0.01) and got["UK1"] == pytest.approx(-65.0, abs=0.01)
    with pytest.raises(Exception):
        ctrl.encode("ControllerTrace", {"Page": 0, "UK": 500.0, "UK1": 0.0, "UTStar": 0.0})


def test_unknown_and_extended_ids_are_ignored(pair):
    ctrl, rig = pair
    frame = _encoder_frame(rig)
    assert ctrl.decode(at(frame, 0.0, arbitration_id=0x7FF)) is None
    assert ctrl.decode(at(frame, 0.0, is_extended_id=True)) is None
    assert not ctrl.rejected


def test_an_fd_frame_is_rejected_by_name_even_with_a_valid_e2e_payload(pair):
    """The contract is classic CAN: an FD frame on a consumed ID is refused before its bytes
    are looked at, and a log reader does not take it for the message either."""
    ctrl, rig = pair
    frame = _encoder_frame(rig)
    got = ctrl.decode(at(frame, 0.0, is_fd=True))
    assert isinstance(got, Rejection) and got.reason is Reason.FD and "8 bytes" in got.detail
    assert ctrl.decode(at(frame, 0.0, is_fd=True, data=frame.data * 8)).reason is Reason.FD
    assert ctrl.rejected == {Reason.FD: 2}
    assert isinstance(ctrl.decode(_encoder_frame(rig)), EncoderSample)  # the next classic frame passes
    assert ctrl.decode_any(at(frame, 0.0, is_fd=True)) is None
    assert ctrl.decode_any(at(frame, 0.0, is_extended_id=True)) is None
    assert ctrl.decode_any(frame)[0] == "BodyEncoder"


def test_a_frame_the_dbc_cannot_decode_is_rejected_as_undecodable(pair):
    """A trace page that the DBC does not define (the mux selector is 4 bits, pages are 0-3)."""
    ctrl, _ = pair
    listener = Codec(consume=("trace",), produce=())
    page = ctrl.encode("ControllerTrace", {"Page": 0, "UK": 0.0, "UK1": 0.0, "UTStar": 0.0})
    data = bytearray(page.data)
    data[1] = (data[1] & 0x0F) | (9 << 4)  # page 9
    data = bytes(apply_profile2_crc(bytes(data), data_id(page.arbitration_id)))
    got = listener.decode(Frame(page.arbitration_id, data))
    assert got.reason is Reason.UNDECODABLE and listener.rejected == {Reason.UNDECODABLE: 1}
    assert ctrl.decode_any(Frame(page.arbitration_id, data)) is None  # the log reader skips it
    assert ctrl.decode_any(Frame(0x7FF, bytes(8))) is None  # and an ID of no DBC message


def test_counter_check_tolerates_one_lost_frame_and_invalidates_after_repeated_bad_ones():
    c = CounterCheck()
    assert all(c.accept(i % 16) for i in range(20))
    assert c.accept(21 % 16)  # one frame lost: fine
    accepted = [c.accept(x) for x in (10, 3, 8, 14, 4)]  # five wild jumps (steps 5, 9, 5, 6, 6)
    assert accepted == [True, True, True, True, False]
    # good steps pay the failures back
    assert [c.accept(x % 16) for x in range(5, 9)] == [True, True, True, True]


def test_filters_name_exactly_the_consumed_ids(pair):
    ctrl, rig = pair
    assert sorted(f["can_id"] for f in ctrl.filters()) == sorted(ctrl.frame_id(n) for n in CONTROLLER_RX)
    assert [f["can_id"] for f in rig.filters()] == [rig.frame_id("torque_command")]


@settings(max_examples=3000, deadline=None)
@given(fid_index=st.integers(0, 3), data=st.binary(min_size=0, max_size=12))
def test_no_byte_string_crashes_the_decoder(fid_index, data):
    ctrl = Codec(CONTROLLER_RX, CONTROLLER_TX)
    fid = [0x110, 0x120, 0x130, 0x7FF][fid_index]
    got = ctrl.decode(Frame(fid, data))
    assert got is None or isinstance(got, (Rejection, EncoderSample, Trigger, DemandSample))


@settings(max_examples=2000, deadline=None)
@given(data=st.binary(min_size=8, max_size=8))
def test_random_payloads_with_a_valid_crc_are_decoded_or_rejected_by_range(data):
    """Past the CRC and counter checks the content itself is still validated."""
    ctrl = Codec(CONTROLLER_RX, CONTROLLER_TX)
    frame = bytes(apply_profile2_crc(data, data_id(0x120)))
    got = ctrl.decode(Frame(0x120, frame))
    if isinstance(got, Trigger):
        assert 0 <= got.crank_angle <= 720 and 0 <= got.latch_delay <= 0.0255
    else:
        assert got.reason is Reason.RANGE


# --- ActuatorFeedback (0x170): the actuator's report of each update, rig -> controller --------
def test_actuator_feedback_goes_from_the_rig_to_the_controller_as_a_typed_report(pair):
    ctrl, rig = pair
    assert "actuator_feedback" in CONTROLLER_RX and "actuator_feedback" in RIG_TX
    # the DBC's Latch values (VAL_) are the core's Latch
    choices = ctrl.mapping.role("actuator_feedback").message.get_signal_by_name("Latch").choices
    assert {int(k): str(v) for k, v in choices.items()} == {int(v): v.name.lower() for v in Latch}
    assert rig.frame_id("actuator_feedback") == 0x170
    sent = [ActuatorFeedbackOut(-12.346, 200, Latch.ON_TIME, 0.03712),
            ActuatorFeedbackOut(64.998, 201, Latch.LATE, 0.0),
            ActuatorFeedbackOut(-65.0, 255, Latch.MISSED, 0.65535)]
    for i, message in enumerate(sent):
        frame = rig.pack(message)
        assert frame.arbitration_id == 0x170 and len(frame.data) == 8
        assert check_profile2_crc(frame.data, 0x70)  # E2E profile 2, data ID = the ID's low byte
        assert frame.data[1] & 0x0F == i  # its own alive counter
        got = ctrl.decode(at(frame, 3.0 + i))
        assert type(got) is ActuatorReport
        assert got == ActuatorReport(3.0 + i, pytest.approx(message.torque, abs=0.001), message.event, message.latch,
                                     pytest.approx(message.held_for, abs=1.1e-5))  # 0.65535: pinned, below
    assert not ctrl.rejected and ctrl.take_lost() == 0
    assert rig.decode(at(rig.pack(sent[0]), 0.0)) is None  # the rig itself does not consume it
    name, signals = ctrl.decode_any(rig.pack(sent[1]))  # a log reader sees it by name
    assert name == "ActuatorFeedback" and signals["Latch"] == Latch.LATE and signals["Event"] == 201


def test_actuator_feedback_pins_held_for_and_refuses_anything_else_out_of_range(pair):
    """HeldFor is pinned to the largest value the receiver accepts: raw 65535 decodes to
    0.6553500000000001 s, past the DBC's 0.65535, so a hold pinned there would be refused by
    range; it goes out as 0.65534 s. Anything else out of range is not sent at all."""
    ctrl, rig = pair
    for held, pinned in ((3.5, 0.65534), (0.655349, 0.65534), (0.65535, 0.65534), (-1.0, 0.0)):
        got = ctrl.decode(rig.pack(ActuatorFeedbackOut(1.0, 7, Latch.MISSED, held)))
        assert isinstance(got, ActuatorReport), (held, got)
        assert got.held_for == pytest.approx(pinned, abs=1e-9) and got.latch == Latch.MISSED
        assert got.torque == pytest.approx(1.0)
    for bad in (ActuatorFeedbackOut(65.5, 7, Latch.ON_TIME, 0.01), ActuatorFeedbackOut(0.0, 256, Latch.ON_TIME, 0.01),
                ActuatorFeedbackOut(0.0, 7, 3, 0.01), ActuatorFeedbackOut(0.0, -1, Latch.ON_TIME, 0.01)):
        with pytest.raises(ValueError, match="outside the DBC range"):
            rig.pack(bad)
    with pytest.raises(ValueError, match="not finite"):
        rig.pack(ActuatorFeedbackOut(0.0, 7, Latch.ON_TIME, math.inf))  # not even a pinned signal
    assert not ctrl.rejected


def test_a_pinned_trace_value_is_one_the_receiver_accepts(pair):
    """The same for the trace's pinned Hold and TStar (ControllerTrace) on a listener's codec."""
    ctrl, _ = pair
    listener = Codec(consume=("trace",), produce=())
    got = listener.decode(ctrl.pack(TraceTickOut(1.0, 5.0)))
    assert isinstance(got, TraceTickOut) and got.hold == pytest.approx(0.65534, abs=1e-9)
    got = listener.decode(ctrl.pack(TraceTimingOut(0.9, 0.0)))
    assert isinstance(got, TraceTimingOut) and got.t_star == pytest.approx(0.65534, abs=1e-9)


def test_actuator_feedback_is_checked_like_every_consumed_frame(pair):
    """A Latch of 3 (the 2-bit field holds it, the DBC's range does not) is refused by range,
    a flipped bit by the CRC."""
    ctrl, rig = pair
    fid = rig.frame_id("actuator_feedback")
    good = rig.pack(ActuatorFeedbackOut(2.5, 9, Latch.ON_TIME, 0.03))
    bad = bytearray(good.data)
    bad[2] ^= 0x04  # a bit of AppliedTorque flipped in transit
    assert ctrl.decode(Frame(fid, bytes(bad))).reason is Reason.CRC
    latch3 = bytearray(rig.pack(ActuatorFeedbackOut(2.5, 10, Latch.ON_TIME, 0.03)).data)
    latch3[5] |= 0x03
    got = ctrl.decode(Frame(fid, bytes(apply_profile2_crc(bytes(latch3), data_id(fid)))))
    assert got.reason is Reason.RANGE and "Latch = 3" in got.detail
    assert ctrl.rejected == {Reason.CRC: 1, Reason.RANGE: 1}


def test_frames_lost_are_counted_per_message_from_the_alive_counter_gaps(pair):
    """A step of k (2..15) is k - 1 frames lost, whether or not the check then accepts the frame;
    a repeat loses none. What is accepted or refused is the check's as before."""
    ctrl, rig = pair
    frames = [_encoder_frame(rig) for _ in range(40)]  # counters 0..15, 0..15, 0..7
    keep = [0, 1, 3, 4, 8]  # steps 1, 2 (1 lost), 1, 4 (3 lost)
    assert all(isinstance(ctrl.decode(frames[i]), EncoderSample) for i in keep)
    assert ctrl.lost == {"BodyEncoder": 4} and ctrl.take_lost() == 4 and ctrl.take_lost() == 0
    assert ctrl.decode(frames[8]).reason is Reason.COUNTER  # a repeat: refused, nothing lost
    assert ctrl.take_lost() == 0
    # the wrap: counter 15 -> 1 is a step of 2
    assert isinstance(ctrl.decode(frames[15]), EncoderSample)  # 9..14 lost: 6
    assert isinstance(ctrl.decode(frames[17]), EncoderSample)  # 16 lost: 1
    demand = rig.encode("DriverDemand", {"Force": 1.0})
    for _ in range(4):
        rig.encode("DriverDemand", {"Force": 1.0})  # four demand frames never sent
    assert isinstance(ctrl.decode(demand), DemandSample)  # the first of its message: no gap to judge
    assert isinstance(ctrl.decode(rig.encode("DriverDemand", {"Force": 1.0})), DemandSample)  # step 5
    assert ctrl.lost == {"BodyEncoder": 11, "DriverDemand": 4}
    assert ctrl.take_lost() == 11
    # a frame refused for its CRC never reaches the counter: the next good one shows the gap
    corrupt = bytearray(frames[18].data)
    corrupt[4] ^= 0x10
    assert ctrl.decode(Frame(frames[18].arbitration_id, bytes(corrupt))).reason is Reason.CRC
    assert isinstance(ctrl.decode(frames[19]), EncoderSample)
    assert ctrl.take_lost() == 1 and ctrl.lost["BodyEncoder"] == 12


def test_frames_lost_are_counted_even_while_the_counter_check_refuses_every_frame():
    ctrl, rig = Codec(CONTROLLER_RX, CONTROLLER_TX), Codec(RIG_RX, RIG_TX)
    frames = [_encoder_frame(rig) for _ in range(16)]
    got = [ctrl.decode(frames[i]) for i in (0, 3, 6, 9, 12, 15)]  # five jumps of 3: invalid after five
    assert [isinstance(g, EncoderSample) for g in got] == [True, True, True, True, True, False]
    assert ctrl.take_lost() == 10 and ctrl.rejected == {Reason.COUNTER: 1}


def test_as_sent_is_what_a_reader_of_the_frame_decodes(pair):
    """The daemon tells the controller an answer's delay as page 4 carries it (sim/replay.py):
    the value rounded to the signal's step, or None where the frame would pin it at a bound."""
    ctrl, _ = pair
    listener = Codec(consume=("trace",), produce=())
    for delay in (1.234567e-3, 0.1, 0.32765):
        got = listener.decode(ctrl.pack(TraceInputOut(1, delay)))
        assert ctrl.as_sent("trace", "AnswerDelay", delay) == got.answer_delay
        assert abs(got.answer_delay - delay) <= 0.5e-5 + 1e-12
    assert ctrl.as_sent("trace", "AnswerDelay", 0.5) is None  # pinned at the top
    assert ctrl.as_sent("trace", "AnswerDelay", 1e-6) is None  # rounds to the bound 0
