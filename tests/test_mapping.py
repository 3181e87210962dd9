"""Roles mapped onto a rig's own DBC (drivers/mapping.py): the worked examples of
configs/examples/ frame by frame against layouts computed by hand, each protection against an
implementation that is not ours, and every bad mapping refused with one line that names the
file, the role, the field and the reason, by check-config, by `run` and by a reload."""
import logging
import math
import shutil
from pathlib import Path

import pytest
from cantools.autosar.end_to_end import check_profile2_crc, check_profile5_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from ptdamp import configs
from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.mapping import Mapping, pgn_of
from ptdamp.drivers.messages import (CommandSample, DemandSample, EncoderSample, Reason, Rejection, TorqueOut,
                                     Trigger)
from ptdamp.drivers.protection import j1939_checksum, j1939_da_checksum
from ptdamp.service import checks
from ptdamp.service.config import ConfigError, load
from ptdamp.service.daemon import Daemon
from tests.fake_port import FakePort
from tests.test_checks import _cli, _reload

EXAMPLES = configs.path("examples")
J1939, CLASSIC = EXAMPLES / "j1939" / "ptdamp.toml", EXAMPLES / "classic_p5" / "ptdamp.toml"


def pair(path: Path) -> tuple[Codec, Codec]:
    """The controller's codec and the rig's, on one example's mapping."""
    mapping = load(str(path)).mapping()
    return Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=mapping), Codec(RIG_RX, RIG_TX, mapping=mapping)


def stamped(frame: Frame, t: float) -> Frame:
    return Frame(frame.arbitration_id, frame.data, t, frame.is_extended_id)


# --- the examples, frame by frame ---------------------------------------------------------------
def test_both_examples_pass_check_config_and_say_what_the_service_goes_without():
    for path, absent in ((J1939, {"actuator_feedback"}), (CLASSIC, {"actuator_feedback", "trace"})):
        checked = checks.check(str(path))
        assert set(checked.codec.mapping.absent) == absent
        for role in absent:
            assert any(f"[roles.{role}] not mapped" in w for w in checked.warnings), checked.warnings
        assert any("ptdamp's own frames take" in w for w in checked.warnings)
    # EEC1 carries no counter: the engine speed it gives is flagged as unprotected
    assert any("[roles.crank_trigger.engine_speed] protection = \"none\"" in w
               for w in checks.check(str(J1939)).warnings)


def test_tsc1_carries_the_torque_in_percent_of_the_reference_with_override_mode_and_byte_8_by_hand():
    """TSC1 as J1939-71 lays it out, computed here byte by byte: 10 N at 0.52 N per % is 19.2 %,
    raw 19 + 125 = 144 in byte 4; override control mode 2 (torque control) in bits 1-2 of byte 1;
    control purpose 31 in bits 4-8 of byte 5; counter in the low nibble of byte 8 and the
    three-bit checksum above it, over the ID 0x0C00002A (priority 3, PGN 0, to 0x00 from 0x2A)."""
    ctrl, rig = pair(J1939)
    frame = ctrl.pack(TorqueOut(10.0, 1, 7))
    assert frame.is_extended_id and frame.arbitration_id == 0x0C00002A and pgn_of(frame.arbitration_id) == 0
    d = frame.data
    assert d[0] == 0b00_00_00_10 and d[3] == 144 and d[4] == 31 << 3 and d[7] & 0x0F == 0
    total = sum(d[:7]) + 0 + 0x2A + 0x00 + 0x00 + 0x0C
    assert d[7] >> 4 == (((total >> 6) & 3) + (total >> 3) + total) & 7
    got = rig.decode(stamped(frame, 1.0))
    # TSC1 echoes no event; the torque comes back within half a step of 0.52 N
    assert isinstance(got, CommandSample) and got.event is None and got.mode == 1
    assert got.torque == pytest.approx(10.0, abs=0.26)
    counters = [ctrl.pack(TorqueOut(0.0, 1, 0)).data[7] & 0x0F for _ in range(9)]
    assert counters == [1, 2, 3, 4, 5, 6, 7, 0, 1]  # TSC1's counter runs 0-7


def test_the_daq_encoder_is_big_endian_micrometres_on_a_29_bit_id():
    ctrl, rig = pair(J1939)
    (frame,) = rig.frames(EncoderSample(0.0, -0.01999))
    assert frame.is_extended_id and frame.arbitration_id == 0x18FF2090
    assert frame.data[:4] == (-19990).to_bytes(4, "big", signed=True)
    got = ctrl.decode(stamped(frame, 1.0))
    assert isinstance(got, EncoderSample) and got.x_b == pytest.approx(-0.01999, abs=1e-9)


def test_the_crank_frame_is_found_by_its_pgn_from_any_source_address_with_eec1s_engine_speed():
    """The timing module's frame at another source address (0x81, not the DBC's 0x80) is the
    same PGN: it decodes. The engine speed is EEC1's latest value, until EEC1 falls silent."""
    ctrl, rig = pair(J1939)
    eec1, crank = rig.frames(Trigger(0.0, 540.0, 812.5, 0.0021, 77))
    assert pgn_of(eec1.arbitration_id) == 61444 and pgn_of(crank.arbitration_id) == 65296
    assert ctrl.decode(stamped(eec1, 1.0)) is None  # a source message: kept, not a sample
    moved = Frame((crank.arbitration_id & ~0xFF) | 0x81, crank.data, 1.001, True)
    got = ctrl.decode(moved)
    assert isinstance(got, Trigger) and got.event == 77 and got.engine_speed == 812.5
    assert got.crank_angle == pytest.approx(540.0, abs=0.01) and got.latch_delay == pytest.approx(0.0021, abs=1e-6)
    # the receive filter lets the frame through from any source address, and nothing of another PGN
    assert any(f["extended"] and moved.arbitration_id & f["can_mask"] == f["can_id"] for f in ctrl.filters())
    assert not any(f["extended"] and (0x18FF1180 & f["can_mask"]) == f["can_id"] for f in ctrl.filters())
    # a log reader (the report) keeps EEC1's value as the receiver does
    reader = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=load(str(J1939)).mapping())
    assert reader.read(stamped(crank, 1.0)) is None  # no EEC1 yet: no engine speed to give
    assert reader.read(stamped(eec1, 1.0)) is None
    assert reader.read(stamped(crank, 1.001)).engine_speed == 812.5
    _, crank = rig.frames(Trigger(0.0, 540.0, 812.5, 0.0021, 78))
    stale = ctrl.decode(stamped(crank, 1.0 + 10.0))  # EEC1 silent for 10 s: its speed is no longer known
    assert isinstance(stale, Rejection) and stale.reason is Reason.STALE and "EEC1" in stale.detail


def test_the_classic_example_sends_profile_5_frames_that_cantools_checks_with_the_configured_data_id():
    ctrl, rig = pair(CLASSIC)
    frame = ctrl.pack(TorqueOut(-12.5, 2, 200))
    assert frame.arbitration_id == 0x1F0 and not frame.is_extended_id
    assert check_profile5_crc(frame.data, 0x01F0) and not check_profile5_crc(frame.data, 0x01F1)
    assert frame.data[2] == 0  # the 8-bit counter in byte 3
    got = rig.decode(stamped(frame, 1.0))
    # fallback is TrqReqMode 3 on this rig; -12.5 N is -192.3 Nm, in steps of 0.05 Nm
    assert got.mode == 2 and got.event == 200 and (frame.data[5] & 0x03) == 3
    assert got.torque == pytest.approx(-12.5, abs=0.065 * 0.05 / 2 + 1e-9)
    for sample in (EncoderSample(0.0, 0.0123), Trigger(0.0, 90.0, 1500.0, 0.0042, 5), DemandSample(0.0, -3.25)):
        (f,) = rig.frames(sample)
        data_id = {0x0A1: 0x00A1, 0x0B0: 0x00B0, 0x0C8: 0x00C8}[f.arbitration_id]
        assert check_profile5_crc(f.data, data_id)
        assert type(ctrl.decode(stamped(f, 1.0))) is type(sample)


def test_ptdamps_own_frames_moved_to_free_ids_keep_profile_2_with_their_configured_data_ids():
    ctrl, rig = pair(J1939)
    listener = Codec(consume=("status", "supervisor_status"), produce=(), mapping=load(str(J1939)).mapping())
    from ptdamp.drivers.messages import StatusOut, SupervisorStatusOut
    status = ctrl.pack(StatusOut(1, 0, 0, 0, 0, 0))
    sup = ctrl.pack(SupervisorStatusOut(0, 0, 0, 0, 0))
    assert (status.arbitration_id, sup.arbitration_id) == (0x18FF302A, 0x18FF322A) and status.is_extended_id
    assert check_profile2_crc(status.data, 0x30) and check_profile2_crc(sup.data, 0x32)
    assert isinstance(listener.decode(stamped(status, 1.0)), StatusOut)


def test_a_command_frame_from_another_source_address_fails_the_j1939_checksum():
    """The checksum covers the identifier: the same payload from address 0x2B is no TSC1 of ours."""
    ctrl, rig = pair(J1939)
    frame = ctrl.pack(TorqueOut(5.0, 1, 0))
    spoof = Frame(frame.arbitration_id + 1, frame.data, 1.0, True)
    rig_spoof = Codec(RIG_RX, RIG_TX, mapping=load(str(J1939)).mapping())
    rig_spoof._rx_ext[spoof.arbitration_id] = rig_spoof._rx_ext[frame.arbitration_id]
    got = rig_spoof.decode(spoof)
    assert isinstance(got, Rejection) and got.reason is Reason.CRC


@settings(max_examples=200, deadline=None)
@given(torque=st.floats(-65.0, 65.0), x_b=st.floats(-0.5, 0.5), force=st.floats(-31.0, 31.0))
def test_every_value_in_range_crosses_each_mapped_bus_within_half_a_step(torque, x_b, force):
    for path, step in ((J1939, {"torque": 0.52, "x_b": 1e-6, "force": 1e-3}),
                       (CLASSIC, {"torque": 0.065 * 0.05, "x_b": 2e-6, "force": 1e-3})):
        ctrl, rig = pair(path)
        got = rig.decode(stamped(ctrl.pack(TorqueOut(torque, 1, 3)), 1.0))
        assert abs(got.torque - torque) <= step["torque"] / 2 + 1e-9
        (enc,) = rig.frames(EncoderSample(0.0, x_b))
        assert abs(ctrl.decode(stamped(enc, 1.0)).x_b - x_b) <= step["x_b"] / 2 + 1e-12
        (dem,) = rig.frames(DemandSample(0.0, force))
        assert abs(ctrl.decode(stamped(dem, 1.0)).force - force) <= step["force"] / 2 + 1e-9


# --- the J1939 checksums against the published formula --------------------------------------
def test_j1939_checksums_match_vectors_worked_by_hand_from_the_published_formula():
    """No published frame with its checksum was found (SAE's documents are not public). The
    vectors are worked by hand from the formula as engine makers publish it for TSC1 (Deutz, in
    the CODESYS forum thread 8444f965e4; the same text in Enovation Controls' community post
    360000461313) and from the Digital Annex's four-bit fold for XBR (allaboutcircuits thread
    208340), for the TSC1 of that thread: ID 0x0C000011, bytes 1-7 = 01..07, counter 3. The
    sum is 1+...+7 = 28, + 3, + 0x11 + 0x00 + 0x00 + 0x0C = 60; TSC1: ((60 >> 6) & 3) + (60 >> 3)
    + 60 = 0 + 7 + 60 = 67, & 7 = 3; the four-bit fold: (60 >> 4) + 60 = 63, & 15 = 15."""
    data = bytes([1, 2, 3, 4, 5, 6, 7, 0x03])
    assert j1939_checksum(data, 0x0C000011) == 3 and j1939_da_checksum(data, 0x0C000011) == 15
    # byte 1 = 0xFF, the rest 0, ID 0x0CF00400: 255 + 0x0C + 0xF0 + 0x04 = 511; TSC1: (511 >> 6) & 3 = 3,
    # 511 >> 3 = 63, 3 + 63 + 511 = 577, & 7 = 1; the four-bit fold: 31 + 511 = 542, & 15 = 14
    frame = bytes([0xFF, 0, 0, 0, 0, 0, 0, 0])
    assert j1939_checksum(frame, 0x0CF00400) == 1 and j1939_da_checksum(frame, 0x0CF00400) == 14
    # the checksum's own nibble is no part of the sum
    assert j1939_checksum(bytes([1, 2, 3, 4, 5, 6, 7, 0xF3]), 0x0C000011) == 3


# --- bad mappings ----------------------------------------------------------------------------
BAD = {  # name: (edit of the J1939 example's config, the line's text after the file)
    "a missing signal": (('x_b = { signal = "PositionUm"', 'x_b = { signal = "PositionMm"'),
                         "[roles.body_position] x_b: no signal 'PositionMm' in BodyPos"),
    "a role in the wrong direction": (('message = "TSC1"', 'message = "EEC1"'),
                                      "[roles.torque_command] message: EEC1 is sent by EngineECU in the DBC, not by "
                                      "Damper"),
    "a scale that overflows its bits": (('scale = 0.52', 'scale = 0.2'), "[limits] u_min = -50"),
    "a protection whose signals are absent": (('protection = "counter"\ncounter = "SeqCounter"\nx_b',
                                               'protection = "j1939"\nx_b'),
                                              "[roles.body_position] protection: j1939 on BodyPos: j1939 needs no "
                                              "checksum signal at bit 60, 4 bits, little endian"),
    "a PGN not in the DBC": (("pgn = 65296", "pgn = 65297"), "[roles.crank_trigger] message: pgn = 0xff11: not in "
                                                              "the DBC"),
    "two roles on one frame with clashing fields": (('message = "DriveForce"\nprotection = "counter"\n'
                                                     'counter = "SeqCounter"\nforce = { signal = "PropForce"',
                                                     'message = "BodyPos"\nprotection = "counter"\n'
                                                     'counter = "SeqCounter"\nforce = { signal = "PositionUm"'),
                                                    "[roles.driver_demand] force: signal PositionUm of BodyPos also "
                                                    "carries body_position.x_b"),
    "an unknown protection name": (('protection = "j1939"    #', 'protection = "autosar_p4"    #'),
                                   "[roles.torque_command] protection: 'autosar_p4': unknown protection; known: "
                                   "autosar_p2, autosar_p5, j1939, j1939_da, counter, none"),
}


def example_copy(tmp_path: Path, edit: tuple[str, str] | None = None, example: Path = J1939) -> Path:
    folder = tmp_path / example.parent.name
    shutil.copytree(example.parent, folder, dirs_exist_ok=True)
    path = folder / "ptdamp.toml"
    if edit:
        text = path.read_text()
        assert edit[0] in text, edit[0]
        path.write_text(text.replace(*edit, 1))
    return path


@pytest.mark.parametrize("case", BAD)
def test_each_bad_mapping_is_refused_by_check_config_and_run_with_one_line_and_no_traceback(tmp_path, case):
    edit, line = BAD[case]
    path = example_copy(tmp_path, edit)
    with pytest.raises(ConfigError) as exc:
        checks.check(str(path))
    assert f"{path}: {line}" in str(exc.value), str(exc.value)
    for args in (("check-config", str(path)), ("run", "--config", str(path))):
        got = _cli(*args)
        assert got.returncode == 1 and "Traceback" not in got.stderr, got.stderr
        assert f"{path}: {line}" in got.stderr, got.stderr


@pytest.mark.parametrize("case", BAD)
def test_each_bad_mapping_is_refused_by_a_reload_which_keeps_the_running_one(tmp_path, case, caplog):
    edit, line = BAD[case]
    path = example_copy(tmp_path)
    daemon = Daemon(checks.check(str(path)), FakePort())
    good = path.read_text()
    path.write_text(good.replace(*edit, 1))
    with caplog.at_level(logging.ERROR, logger="ptdamp.daemon"):
        _reload(daemon)
    assert daemon.counts.reloads_refused == 1 and daemon.counts.internal_errors == 0
    assert any(f"reload refused, running configuration kept: {path}: {line}" in r.getMessage()
               for r in caplog.records), [r.getMessage() for r in caplog.records]
    assert daemon.codec.mapping.role("torque_command").message.name == "TSC1"


def test_every_problem_of_a_mapping_is_reported_at_once(tmp_path):
    path = example_copy(tmp_path)
    text = path.read_text()
    for old, new in (BAD["a missing signal"][0], BAD["a PGN not in the DBC"][0], BAD["an unknown protection name"][0]):
        text = text.replace(old, new, 1)
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        checks.check(str(path))
    lines = str(exc.value).splitlines()
    assert len(lines) == 3 and all(x.startswith(f"{path}: [roles.") for x in lines), lines


def test_a_timeout_under_two_cycles_and_a_transmit_id_another_node_uses_are_refused(tmp_path):
    path = example_copy(tmp_path, ('counter = "SeqCounter"\nx_b', 'timeout = 0.0015\ncounter = "SeqCounter"\nx_b'))
    with pytest.raises(ConfigError, match=r"\[roles.body_position\] timeout: 0.0015 s: must be at least two cycle"):
        checks.check(str(path))
    # ptdamp's status moved onto the ID of the DBC's wheel speeds, which no role maps
    path = example_copy(tmp_path, ("frame_id = 0x3F0", "frame_id = 0x200"), CLASSIC)
    with pytest.raises(ConfigError, match=r"\[roles.status\] frame_id: 0x200 is also the DBC's WheelSpeeds; ptdamp "
                                          r"would send on another node's ID"):
        checks.check(str(path))


def test_a_role_without_protection_runs_and_is_flagged_at_start_and_in_status(tmp_path):
    path = example_copy(tmp_path, ('protection = "counter"\ncounter = "SeqCounter"\nx_b',
                                   'protection = "none"\nx_b'))
    checked = checks.check(str(path))
    assert any("[roles.body_position] protection = \"none\"" in w for w in checked.warnings)
    daemon = Daemon(checked, FakePort())
    line = daemon._status_line()
    assert "unprotected body_position" in line and "not on the bus actuator_feedback" in line


def test_the_shipped_contract_is_the_mapping_without_roles():
    """No [roles]: every role on configs/rig.dbc by its contract name, E2E profile 2 with the low
    byte of the ID, 11-bit IDs."""
    m = Mapping.load({})
    assert not m.mapped and not m.absent
    for name, b in m.bindings.items():
        assert b.message.name == b.role.contract and not b.extended
        assert b.protection.name == "autosar_p2" and b.protection.data_ids == (b.frame_id & 0xFF,) * 16


def test_the_daemon_answers_a_mapped_trigger_with_a_tsc1_frame(tmp_path):
    daemon, port = Daemon(checks.check(str(J1939)), FakePort()), None
    port = daemon.port
    _, rig = pair(J1939)
    t = 100.0
    for k in range(40):
        (enc,) = rig.frames(EncoderSample(0.0, -0.02))
        daemon.on_frame(stamped(enc, t + 1e-3 * k))
    (dem,) = rig.frames(DemandSample(0.0, 2.0))
    daemon.on_frame(stamped(dem, t + 0.035))
    daemon.learn()
    daemon.tick(t + 0.040)
    for f in rig.frames(Trigger(0.0, 0.0, 800.0, 0.002, 9)):
        daemon.on_frame(stamped(f, t + 0.041))
    answers = [s for s in (rig.decode(stamped(f, 1.0)) for f in port.sent) if isinstance(s, CommandSample)]
    assert answers and all(math.isfinite(a.torque) and a.event is None for a in answers)
    assert {f.arbitration_id for f in port.sent} >= {0x0C00002A, 0x18FF302A}
