"""The shipped contract through the mapping is the contract as it was: the same typed values give
the same frames, byte for byte, as the codec did before roles and mappings existed (the digest
below was computed by the codec at 58ac93a from the same seeded sequence, the rig's frames by
signal name as the rig then sent them)."""
import hashlib
import random
import tomllib

from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec
from ptdamp.drivers.mapping import Mapping
from ptdamp.drivers.messages import (ActuatorFeedbackOut, DemandSample, EncoderSample, StatusOut,
                                     SupervisorStatusOut, TorqueOut, TraceCommandsOut, TraceInputOut, TraceTickOut,
                                     TraceTimingOut, TraceWeightsOut, Trigger)

DIGEST_58AC93A = "45d3177a6bb7627ae84cfcc6550ca021f6016191432dfdc709a72c32090df076"


# the shipped contract written out as a mapping, as docs/bus.md begins it
CONTRACT_ROLES = """
node = "Controller"
[body_position]
message = "BodyEncoder"
protection = "autosar_p2"
data_id = 0x10
x_b = "Position"
[crank_trigger]
message = "CrankTrigger"
protection = "autosar_p2"
data_id = 0x20
crank_angle = "CrankAngle"
engine_speed = "EngineSpeed"
latch_delay = "LatchDelay"
event = "Event"
[driver_demand]
message = "DriverDemand"
protection = "autosar_p2"
data_id = 0x30
force = "Force"
[torque_command]
message = "TorqueCommand"
protection = "autosar_p2"
data_id = 0x40
torque = "Torque"
mode = "Mode"
event = "Event"
[actuator_feedback]
message = "ActuatorFeedback"
protection = "autosar_p2"
data_id = 0x70
torque = "AppliedTorque"
event = "Event"
latch = "Latch"
held_for = "HeldFor"
[status]
[trace]
[supervisor_status]
"""


def test_a_seeded_sequence_of_frames_is_byte_identical_to_the_contract_before_mappings():
    assert digest(Codec(CONTROLLER_RX, CONTROLLER_TX), Codec(RIG_RX, RIG_TX)) == DIGEST_58AC93A


def test_the_contract_written_out_as_a_mapping_sends_the_same_frames():
    m = Mapping.load(tomllib.loads(CONTRACT_ROLES))
    assert m.mapped and digest(Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=m),
                               Codec(RIG_RX, RIG_TX, mapping=m)) == DIGEST_58AC93A


def digest(ctrl: Codec, rig: Codec) -> str:
    rng = random.Random(24)
    h = hashlib.sha256()
    for _ in range(400):
        frames = [
            ctrl.pack(TorqueOut(rng.uniform(-60, 60), rng.randrange(3), rng.randrange(256))),
            ctrl.pack(StatusOut(rng.randrange(3), rng.randrange(256), rng.randrange(1000), rng.randrange(1000),
                                rng.randrange(1000), rng.randrange(1000))),
            ctrl.pack(TraceCommandsOut(rng.uniform(-80, 80), rng.uniform(-80, 80), rng.uniform(-60, 60))),
            ctrl.pack(TraceTimingOut(rng.uniform(0, 0.8), rng.uniform(-0.05, 0.05))),
            ctrl.pack(TraceWeightsOut(tuple(rng.random() for _ in range(6)))),
            ctrl.pack(TraceTickOut(rng.uniform(0, 5000), rng.uniform(0, 0.9))),
            ctrl.pack(TraceInputOut(rng.randrange(2**33), rng.choice([None, rng.uniform(0, 0.5)]))),
            ctrl.pack(SupervisorStatusOut(rng.randrange(4), rng.randrange(128), rng.randrange(10**5),
                                          rng.randrange(999), rng.randrange(999))),
            rig.pack(ActuatorFeedbackOut(rng.uniform(-60, 60), rng.randrange(256), rng.randrange(3), rng.uniform(0, 1))),
            rig.pack(EncoderSample(0.0, rng.uniform(-0.05, 0.05))),
            rig.pack(Trigger(0.0, rng.uniform(0, 720), rng.uniform(500, 6000), rng.uniform(0, 0.0255),
                             rng.randrange(256))),
            rig.pack(DemandSample(0.0, rng.uniform(-30, 30))),
        ]
        for f in frames:
            h.update(f.arbitration_id.to_bytes(4, "little") + bytes(f.data))
    return h.hexdigest()
