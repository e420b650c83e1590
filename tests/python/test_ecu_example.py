#!/usr/bin/env python3
"""The documented Python ECU (examples/python/ecu.py) against the DBC with cantools:
the new ControllerRequest frames encode and decode, carry a valid E2E CRC, echo the
body frame's counter, and a 50 kN request is representable (the runner clips it)."""

import os
import sys
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "examples", "python"))

import cantools  # noqa: E402
import ecu  # noqa: E402


def sensor_set(db, counter, susp_v):
    frames = []
    for name, v in (("SensorFeedbackFront", susp_v[0]), ("SensorFeedbackRear", susp_v[1])):
        m = db.get_message_by_name(name)
        raw = bytearray(m.encode({"crc": 0, "alive_counter": counter, "body_velocity_mps": 0.0,
                                  "suspension_velocity_mps": v, "suspension_deflection_m": 0.0}, strict=True))
        raw[0] = ecu.e2e_crc(ecu.data_id(m), raw)
        frames.append((m.frame_id, bytes(raw)))
    m = db.get_message_by_name("SensorFeedbackBody")
    raw = bytearray(m.encode({"crc": 0, "alive_counter": counter, "body_accel_mps2": 0.0,
                              "pitch_rate_radps": 0.0, "heave_velocity_mps": 0.0}, strict=True))
    raw[0] = ecu.e2e_crc(ecu.data_id(m), raw)
    frames.append((m.frame_id, bytes(raw)))
    return frames


class EcuExample(unittest.TestCase):
    def setUp(self):
        self.db = cantools.database.load_file(ecu.DBC, strict=True)

    def test_controller_request_round_trip_with_cantools(self):
        m = self.db.get_message_by_name("ControllerRequest1")
        self.assertEqual(m.frame_id, 0x131)
        self.assertEqual(ecu.data_id(m), 0x4831)
        raw = bytearray(m.encode({"crc": 0, "alive_counter": 4, "sensor_counter": 11,
                                  "force_request_n": 50000.0, "valid": 1}, strict=True))
        raw[0] = ecu.e2e_crc(ecu.data_id(m), raw)
        back = m.decode(bytes(raw))
        self.assertAlmostEqual(back["force_request_n"], 50000.0, places=6)
        self.assertEqual((back["sensor_counter"], back["alive_counter"], back["valid"]), (11, 4, 1))
        self.assertEqual(raw[1], 0xB4)  # the same bytes as can-protocol's frames test

    def test_the_example_ecu_answers_each_set(self):
        e = ecu.Ecu(self.db)
        ref = [ecu.Pid(1200.0, 450.0, 500.0, 20.0, 1e-3, 5000.0) for _ in range(2)]
        for k in range(20):
            v = (0.01 * k, -0.02 * k)
            out = []
            for can_id, data in sensor_set(self.db, k % 16, v):
                out += e.on_frame(can_id, data)
            self.assertEqual([i for i, _ in out], [0x130, 0x131])
            for i, (can_id, data) in enumerate(out):
                m = self.db.get_message_by_frame_id(can_id)
                self.assertEqual(data[0], ecu.e2e_crc(ecu.data_id(m), data))
                sig = m.decode(data)
                self.assertEqual(sig["sensor_counter"], k % 16)
                self.assertEqual(sig["alive_counter"], k % 16)
                self.assertEqual(sig["valid"], 1)
                self.assertAlmostEqual(sig["force_request_n"], ref[i].update(-v[i]), delta=0.006)

    def test_a_bad_crc_gives_no_valid_request(self):
        e = ecu.Ecu(self.db)
        frames = sensor_set(self.db, 0, (0.1, 0.1))
        bad = bytearray(frames[0][1])
        bad[0] ^= 1
        out = e.on_frame(frames[0][0], bytes(bad))
        out += e.on_frame(*frames[1]) + e.on_frame(*frames[2])
        self.assertTrue(out and all(self.db.get_message_by_frame_id(i).decode(d)["valid"] == 0 for i, d in out))


if __name__ == "__main__":
    unittest.main()
