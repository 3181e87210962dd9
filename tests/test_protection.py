"""Profile 2's CRC by table (drivers/protection.py) against cantools' own, which the shipped
contract is defined by: equal on every payload, so the table only changes the cost."""
import random

from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc, compute_profile2_crc

from ptdamp.drivers.protection import AutosarP2, profile2_crc


def test_profile2_crc_equals_cantools_on_many_random_payloads_and_data_ids():
    rng = random.Random(20261222)
    for _ in range(20000):
        payload = bytes(rng.randrange(256) for _ in range(rng.randint(2, 8)))
        data_id = rng.randrange(256)
        assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id), (payload.hex(), data_id)


def test_seal_and_intact_agree_with_cantools_apply_and_check_including_corrupted_frames():
    rng = random.Random(7)
    ids = tuple(rng.randrange(256) for _ in range(16))  # a data ID per counter value
    p2 = AutosarP2("CRC", "Counter", ids)
    for _ in range(5000):
        payload = bytes(rng.randrange(256) for _ in range(8))
        data_id = ids[payload[1] & 0x0F]
        sealed = p2.seal(payload, 0x120)
        assert sealed == bytes(apply_profile2_crc(payload, data_id))
        assert p2.intact(sealed, 0x120)
        bad = bytearray(sealed)
        bad[rng.randrange(8)] ^= 1 << rng.randrange(8)  # one bit flipped: a CRC-8 catches every one
        assert not p2.intact(bytes(bad), 0x120)
        assert bool(check_profile2_crc(bytes(bad), ids[bad[1] & 0x0F])) is False
    assert not p2.intact(b"\x00", 0x120)  # too short for profile 2, as cantools' check (None) says
