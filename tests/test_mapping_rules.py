"""Each rule of a mapping's reading (drivers/mapping.py, drivers/protection.py) as one case: an
edit of a worked example's [roles] and the one line it must give, or what it must build. The
end-to-end refusals (check-config, run, reload) are in test_mapping.py."""
import copy
import tomllib

import pytest
from cantools.autosar.end_to_end import check_profile2_crc

from ptdamp import configs
from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.mapping import Mapping, MappingError
from ptdamp.drivers.messages import DemandSample, EncoderSample, Reason, Rejection, StatusOut

EXAMPLES = configs.path("examples")


def roles_of(example: str) -> tuple[dict, str]:
    data = tomllib.loads((EXAMPLES / example / "ptdamp.toml").read_text())
    return data["roles"], str(EXAMPLES / example / "rig.dbc")


def edited(example: str, edit) -> tuple[dict, str]:
    roles, dbc = roles_of(example)
    roles = copy.deepcopy(roles)
    edit(roles)
    return roles, dbc


def setter(role: str, **values):
    def edit(roles):
        roles[role].update(values)
    return edit


def dropper(role: str, *keys):
    def edit(roles):
        for k in keys:
            roles[role].pop(k)
    return edit


def whole(role: str, table):
    def edit(roles):
        roles[role] = table
    return edit


J, C = "j1939", "classic_p5"
REFUSED = [  # (example, edit, the line after "F: ")
    (J, lambda r: r.update(node=5), "[roles] node = 5: must be the DBC's name of ptdamp's node"),
    (J, whole("bogus", {}), "[roles.bogus]: unknown role; known: body_position, crank_trigger"),
    (J, whole("status", 5), "[roles.status]: must be a table"),
    (J, whole("driver_demand", {"fixed": "x"}), "[roles.driver_demand] fixed: 'x': must be a demand in N"),
    (J, setter("driver_demand", fixed=2.0), "[roles.driver_demand] fixed: a fixed demand has no message"),
    (J, lambda r: r.pop("body_position"), "[roles.body_position] message: required role, not mapped"),
    (J, setter("torque_command", pgn=0), "[roles.torque_command] message: give one of message, frame_id, pgn, not "
                                         "message, pgn"),
    (J, setter("status", frame_id=-1), "[roles.status] frame_id: -1: must be a CAN ID"),
    (J, dropper("crank_trigger", "pgn"), "[roles.crank_trigger] message: name the message"),
    (J, setter("body_position", message="NoSuch"), "[roles.body_position] message: message = 'NoSuch': not in the DBC"),
    (J, setter("body_position", foo=1), "[roles.body_position] foo: unknown key; known: message, frame_id, pgn"),
    (J, setter("torque_command", source_address=300), "[roles.torque_command] source_address: 300: must be a J1939 "
                                                      "address 0-253"),
    (J, dropper("crank_trigger", "crank_angle"), "[roles.crank_trigger] crank_angle: not mapped: name its signal"),
    (J, setter("body_position", message="TSC1"), "[roles.body_position] message: TSC1 is sent by Damper (ptdamp) in "
                                                 "the DBC; an input must come from another node"),
    (J, dropper("body_position", "protection"), "[roles.body_position] protection: not given; one of autosar_p2"),
    (J, setter("body_position", cycle_time=100), "[roles.body_position] cycle_time: 100: allowed range [0.0001, 60] s"),
    (J, setter("body_position", timeout=-1), "[roles.body_position] timeout: -1: allowed range (0, 60] s"),
    (J, setter("body_position", x_b=5), "[roles.body_position] x_b: 5: must be a signal's name or a table"),
    (J, setter("body_position", x_b={"signal": "PositionUm", "gain": 2}), "[roles.body_position] x_b.gain: unknown "
                                                                           "key; known: signal, scale"),
    (J, setter("torque_command", torque={"value": 1.0}), "[roles.torque_command] torque: an output's field is computed "
                                                         "by ptdamp"),
    (J, setter("body_position", x_b={"value": "a"}), "[roles.body_position] x_b.value: 'a': must be a number"),
    (J, setter("body_position", x_b={"scale": 2.0}), "[roles.body_position] x_b: needs signal = "),
    (J, setter("torque_command", torque={"signal": "EngSpeed", "message": "EEC1"}),
     "[roles.torque_command] torque: an output's field goes in the role's own message"),
    (J, setter("crank_trigger", engine_speed={"signal": "EngSpeed", "pgn": 1234}),
     "[roles.crank_trigger] engine_speed.message: pgn = 0x4d2: not in the DBC"),
    (J, setter("body_position", x_b="SeqCounter"), "[roles.body_position] x_b: SeqCounter is the counter protection's "
                                                   "own signal"),
    (J, setter("body_position", x_b={"signal": "PositionUm", "scale": "a"}),
     "[roles.body_position] x_b.scale: 'a': must be a finite number"),
    (J, setter("body_position", x_b={"signal": "PositionUm", "scale": 0}),
     "[roles.body_position] x_b.scale: 0: no value could be carried"),
    (J, setter("body_position", x_b={"signal": "PositionUm", "values": [0, 1]}),
     "[roles.body_position] x_b.values: x_b is no enumeration (m)"),
    (J, setter("torque_command", mode={"signal": "EngOverrideCtrlMode", "values": "a"}),
     "[roles.torque_command] mode.values: 'a': must list the raw value of each core value"),
    (J, setter("torque_command", mode={"signal": "EngOverrideCtrlMode", "values": [0, 2, 9]}),
     "[roles.torque_command] mode.values: 9 does not fit TSC1.EngOverrideCtrlMode (2 bits, [0, 3])"),
    (J, setter("torque_command", torque={"signal": "EngRqedTorque_TorqueLimit", "scale": 1e308}),
     "[roles.torque_command] torque: TSC1.EngRqedTorque_TorqueLimit at scale 1e+308 does not carry a value back"),
    (J, setter("torque_command", constants=5), "[roles.torque_command] constants: must be a table of signal = value"),
    (J, setter("torque_command", constants={"Nope": 1}), "[roles.torque_command] constants.Nope: no signal Nope in TSC1"),
    (J, setter("torque_command", constants={"EngRqedTorque_TorqueLimit": 0}),
     "[roles.torque_command] constants.EngRqedTorque_TorqueLimit: EngRqedTorque_TorqueLimit already carries a field"),
    (J, setter("torque_command", constants={"OverrideCtrlModePriority": 9}),
     "[roles.torque_command] constants.OverrideCtrlModePriority: 9: outside TSC1.OverrideCtrlModePriority's range"),
    (J, setter("status", frame_id=0x18FF2090), "[roles.status] message: ControllerStatus is also body_position's, in "
                                               "the other direction"),
    (J, setter("trace", frame_id=0x18FF302A), "[roles.trace] frame_id: 0x18ff302a is also status's"),
    (J, setter("body_position", counter="Nope"), "[roles.body_position] protection: counter on BodyPos: no counter "
                                                 "signal 'Nope'"),
    (J, setter("body_position", counter="PositionUm"), "[roles.body_position] protection: counter on BodyPos: counter "
                                                       "signal PositionUm must be unsigned and little endian"),
    (J, setter("body_position", protection="autosar_p2", data_id=1),
     "[roles.body_position] protection: autosar_p2 on BodyPos: autosar_p2 needs no crc signal at bit 0, 8 bits"),
    (J, setter("status", data_id=[1, 2]), "[roles.status] protection: autosar_p2 on ControllerStatus: autosar_p2 "
                                          "data_id must be one integer 0-255, or a list of 16"),
    (C, dropper("body_position", "data_id"), "[roles.body_position] protection: autosar_p5 on ChassisPosition: "
                                             "autosar_p5 needs a data_id (AUTOSAR data IDs come from the ARXML"),
    (C, setter("body_position", data_id=70000), "[roles.body_position] protection: autosar_p5 on ChassisPosition: "
                                                "autosar_p5 data_id must be an integer 0-65535"),
]


@pytest.mark.parametrize("example, edit, line", REFUSED, ids=[line.split(":")[0] + " " + line.split(":")[1][:30]
                                                               for _, _, line in REFUSED])
def test_each_rule_refuses_its_case_with_its_line(example, edit, line):
    roles, dbc = edited(example, edit)
    with pytest.raises(MappingError) as exc:
        Mapping.load(roles, dbc, "F")
    assert any(p.startswith(f"F: {line}") for p in exc.value.problems), exc.value.problems


def test_a_fixed_demand_takes_the_place_of_the_demand_frame():
    roles, dbc = edited(J, whole("driver_demand", {"fixed": 2.5}))
    m = Mapping.load(roles, dbc, "F")
    assert m.fixed_demand == 2.5 and "driver_demand" in m.absent and m.role("driver_demand") is None


def test_a_message_by_frame_id_and_an_output_at_its_own_source_address():
    roles, dbc = edited(J, lambda r: (r["body_position"].pop("message"), r["body_position"].update(frame_id=0x18FF2090),
                                      r["torque_command"].update(source_address=0x2B)))
    m = Mapping.load(roles, dbc, "F")
    assert m.role("body_position").message.name == "BodyPos" and m.role("torque_command").frame_id == 0x0C00002B


def test_an_input_field_the_rig_does_not_send_is_its_constant_value():
    roles, dbc = edited(J, setter("crank_trigger", latch_delay={"value": 0.002}))
    ctrl = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=Mapping.load(roles, dbc, "F"))
    rig = Codec(RIG_RX, RIG_TX, mapping=Mapping.load(*roles_of(J), "F"))
    from ptdamp.drivers.messages import Trigger
    for f in rig.frames(Trigger(0.0, 90.0, 900.0, 0.004, 3)):
        got = ctrl.decode(Frame(f.arbitration_id, f.data, 1.0, True))
    assert got.latch_delay == 0.002 and got.event == 3


def test_profile_2_with_sixteen_data_ids_picks_each_frames_by_its_counter():
    ids = list(range(0x40, 0x50))
    roles, dbc = edited(J, setter("status", data_id=ids))
    ctrl = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=Mapping.load(roles, dbc, "F"))
    for k in range(18):
        data = ctrl.pack(StatusOut(1, 0, 0, 0, 0, 0)).data
        assert data[1] & 0x0F == k % 16 and check_profile2_crc(data, ids[k % 16])
        assert not check_profile2_crc(data, ids[(k + 1) % 16])


SHARED_DBC = """VERSION ""
BS_:
BU_: Daq Ctrl
BO_ 1536 DaqFrame: 8 Daq
 SG_ Pos : 0|32@1- (1e-06,0) [-1|1] "m" Ctrl
 SG_ Force : 32|16@1- (0.001,0) [-30|30] "N" Ctrl
 SG_ Ctr : 48|4@1+ (1,0) [0|15] "" Ctrl
 SG_ Narrow : 56|8@1- (1e-05,0) [-1|1] "m" Ctrl
BO_ 1552 Trig: 8 Daq
 SG_ Angle : 0|16@1+ (0.02,0) [0|720] "deg" Ctrl
 SG_ Speed : 16|16@1+ (0.25,0) [0|10000] "rpm" Ctrl
 SG_ Delay : 32|16@1+ (1e-06,0) [0|0.06] "s" Ctrl
 SG_ Ev : 48|8@1+ (1,0) [0|255] "" Ctrl
BO_ 1568 Cmd: 8 Ctrl
 SG_ Trq : 0|16@1- (0.002,0) [-65|65] "N" Daq
"""


def shared(tmp_path, demand_protection="counter"):
    path = tmp_path / "shared.dbc"
    path.write_text(SHARED_DBC)
    roles = {"node": "Ctrl",
             "body_position": {"message": "DaqFrame", "protection": "counter", "counter": "Ctr", "x_b": "Pos"},
             "driver_demand": {"message": "DaqFrame", "protection": demand_protection, "counter": "Ctr",
                               "force": "Force"},
             "crank_trigger": {"message": "Trig", "protection": "none", "crank_angle": "Angle", "engine_speed": "Speed",
                               "latch_delay": "Delay", "event": "Ev"},
             "torque_command": {"message": "Cmd", "protection": "none", "torque": "Trq"},
             "actuator_feedback": {"enabled": False}, "status": {"enabled": False}, "trace": {"enabled": False},
             "supervisor_status": {"enabled": False}}
    return roles, str(path)


def test_two_roles_on_one_frame_each_get_their_sample_from_it(tmp_path):
    roles, dbc = shared(tmp_path)
    m = Mapping.load(roles, dbc, "F")
    ctrl = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=m)
    payload = m.db.get_message_by_name("DaqFrame").encode({"Pos": 0.0125, "Force": -2.5, "Ctr": 0, "Narrow": 0})
    got = ctrl.decode(Frame(1536, payload, 1.0))
    assert isinstance(got, tuple) and {type(x) for x in got} == {EncoderSample, DemandSample}
    assert got[0].x_b == pytest.approx(0.0125) and got[1].force == pytest.approx(-2.5)
    # a value beyond its DBC range in either role's signal rejects the frame, counted once
    bad = m.db.get_message_by_name("DaqFrame").encode({"Pos": 0.0, "Force": 31.0, "Ctr": 1, "Narrow": 0},
                                                      strict=False)
    rej = ctrl.decode(Frame(1536, bad, 1.001))
    assert isinstance(rej, Rejection) and rej.reason is Reason.RANGE and "Force" in rej.detail


def test_two_roles_on_one_frame_with_two_protections_and_a_signal_too_narrow_for_its_range_are_refused(tmp_path):
    roles, dbc = shared(tmp_path, demand_protection="none")
    with pytest.raises(MappingError) as exc:
        Mapping.load(roles, dbc, "F")
    assert exc.value.problems == ["F: [roles.driver_demand] protection: DaqFrame is also body_position's, with "
                                  "another protection"]
    roles, dbc = shared(tmp_path)
    roles["body_position"]["x_b"] = "Narrow"
    with pytest.raises(MappingError) as exc:
        Mapping.load(roles, dbc, "F")
    assert exc.value.problems == ["F: [roles.body_position] x_b: DaqFrame.Narrow: 8 bits signed at scale 1e-05 cannot "
                                  "carry its range [-1, 1]"]
