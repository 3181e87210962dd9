"""The answer path's frames at their bit positions (drivers/bitfields.py) against cantools: every
plain message of the shipped DBCs read and placed as cantools decodes and encodes it, and the
codec's frames and rejections the same with its fast path and without it."""
import random

import cantools
import pytest

from ptdamp import configs
from ptdamp.drivers.bitfields import Layout
from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import Rejection, TorqueOut, Trigger
from ptdamp.service.config import load

DBCS = [configs.path("rig.dbc"), *(configs.path("examples") / name / "rig.dbc" for name in ("classic_p5", "j1939"))]
MAPPINGS = {"contract": None, **{name: configs.path("examples") / name / "ptdamp.toml" for name in ("classic_p5", "j1939")}}


def _plain_messages():
    for dbc in DBCS:
        for msg in cantools.database.load_file(str(dbc)).messages:
            names = tuple(s.name for s in msg.signals)
            layout = Layout.of(msg, names)
            if layout is not None:
                yield pytest.param(msg, names, layout, id=f"{dbc.parent.name}/{msg.name}")


PLAIN = list(_plain_messages())


def test_every_message_on_the_answer_path_has_a_plain_layout():
    """Else the fast path is not taken where it is meant to be, and nothing else would say so."""
    assert Codec()._tx["torque_command"].fast is not None
    assert all(rx.fast is not None for rx in Codec()._rx.values())


@pytest.mark.parametrize("msg, names, layout", PLAIN)
def test_a_plain_layout_reads_what_cantools_decodes(msg, names, layout):
    rng = random.Random(msg.frame_id)
    for _ in range(2000):
        data = bytes(rng.getrandbits(8) for _ in range(msg.length))
        assert layout.read(data) == [msg.decode(data, decode_choices=False)[n] for n in names]


@pytest.mark.parametrize("msg, names, layout", PLAIN)
def test_a_plain_layout_places_what_cantools_encodes(msg, names, layout):
    """Random raw values over each signal's whole width, scaled by the signal's own conversion."""
    rng = random.Random(msg.frame_id + 1)
    signals = [msg.get_signal_by_name(n) for n in names]
    for _ in range(2000):
        raws = [rng.randrange(-(1 << (s.length - 1)), 1 << (s.length - 1)) if s.is_signed else
                rng.randrange(1 << s.length) for s in signals]
        values = [s.conversion.raw_to_scaled(r, decode_choices=False) for s, r in zip(signals, raws)]
        assert layout.place(values, msg.length) == msg.encode(dict(zip(names, values)), strict=False, scaling=True)


def test_a_value_its_bits_cannot_carry_is_not_placed():
    msg = cantools.database.load_file(str(configs.path("rig.dbc"))).get_message_by_name("TorqueCommand")
    layout = Layout.of(msg, ("Torque", "Mode", "Event"))
    assert layout.place((65.534, 2, 255), msg.length) is not None
    assert layout.place((65.536, 2, 255), msg.length) is None  # raw 32768: past a signed 16-bit signal
    assert layout.place((0.0, 4, 255), msg.length) is None  # Mode has 2 bits


def codecs(path, slow: bool):
    mapping = None if path is None else load(str(path)).mapping()
    ctrl, rig = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=mapping), Codec(RIG_RX, RIG_TX, mapping=mapping)
    if slow:
        for table in (ctrl._rx, ctrl._rx_ext, ctrl._rx_pgn):
            for rx in table.values():
                rx.fast = None
        for tx in ctrl._tx.values():
            tx.fast = None
    return ctrl, rig


@pytest.mark.parametrize("name", MAPPINGS)
def test_the_codec_decodes_and_rejects_the_same_with_its_fast_path_and_without(name):
    """Triggers with values in and out of range, bits flipped (bad CRCs, and some good ones with
    garbage), counters skipped and repeated: every result, rejection count and lost count equal."""
    fast, rig = codecs(MAPPINGS[name], slow=False)
    slow, _ = codecs(MAPPINGS[name], slow=True)
    rng = random.Random(7)
    frames = []
    for k in range(3000):
        trig = Trigger(0.0, rng.uniform(0, 720), rng.uniform(0, 10000), rng.uniform(0, 0.0255), k % 256)
        try:
            sent = rig.frames(trig)
        except ValueError:  # outside this rig's DBC ranges: the rig does not send it
            continue
        for f in sent:
            data = bytearray(f.data)
            if rng.random() < 0.2:
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            if rng.random() < 0.05:
                continue  # lost on the way: the next counter skips
            frames.append(Frame(f.arbitration_id, bytes(data), 1.0 + k * 0.03, f.is_extended_id))
            if rng.random() < 0.05:
                frames.append(frames[-1])  # a repeat
    got_fast, got_slow = [fast.decode(f) for f in frames], [slow.decode(f) for f in frames]
    assert got_fast == got_slow
    assert sum(isinstance(g, Trigger) for g in got_fast) > 1000
    assert sum(isinstance(g, Rejection) for g in got_fast) > 100
    assert fast.rejected == slow.rejected and fast.lost == slow.lost


@pytest.mark.parametrize("name", MAPPINGS)
def test_the_codec_packs_the_same_commands_with_its_fast_path_and_without(name):
    """And refuses the same ones, with the same error, the counter then left as it was."""
    fast, _ = codecs(MAPPINGS[name], slow=False)
    slow, _ = codecs(MAPPINGS[name], slow=True)
    rng = random.Random(11)
    for k in range(3000):
        torque = rng.choice([rng.uniform(-80.0, 80.0), float("nan"), float("inf"), rng.uniform(-1.0, 1.0)])
        message = TorqueOut(torque, rng.randrange(3), rng.randrange(256))
        outcomes = []
        for codec in (fast, slow):
            try:
                outcomes.append(codec.pack(message))
            except ValueError as exc:
                outcomes.append(str(exc))
        assert outcomes[0] == outcomes[1], message
