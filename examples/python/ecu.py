#!/usr/bin/env python3
"""A controller ECU for halfcar-hil in Python (python-can + cantools).

Runs the skyhook-PID (the paper's gains, relative error signal) on the runner's
sensor frames and answers every cycle with one ControllerRequest per axle, the
way `rt-runner ecu-sim` does. Use it with a bench config that has
`run.controller = "can"` on a Linux box with real vcan or a USB-CAN adapter:

    python3 -m pip install python-can cantools
    rt-runner rig-sim my-bench.toml &                 # or a real rig
    python3 examples/python/ecu.py --channel vcan0 &  # this ECU
    rt-runner run my-bench.toml

Frames (bench-configs/halfcar.dbc, base id 0x100; pass --base-id otherwise):
SensorFeedbackFront/Rear/Body in (the body frame completes a set), then
ControllerRequest0/1 out with `sensor_counter` = the body frame's alive counter,
a CRC-8 SAE J1850 over the E2E data id and bytes 1..7, and a per-frame alive
counter. The runner clips whatever is requested to its envelope.
"""

import argparse
import os

DBC = os.path.join(os.path.dirname(__file__), "..", "..", "bench-configs", "halfcar.dbc")


def crc8_sae_j1850(data, reg=0xFF):
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ 0xFF


def e2e_crc(data_id, payload):
    """byte 0 of every frame: CRC over the data id (little-endian) and bytes 1..7."""
    return crc8_sae_j1850(bytes([data_id & 0xFF, data_id >> 8]) + bytes(payload[1:8]))


def data_id(msg):
    return int(msg.dbc.attributes["E2E_DataID"].value)


class Pid:
    """Parallel PID with a filtered derivative and back-calculation anti-windup, the same
    discrete form as controller/src/pid.rs (so this ECU matches `rt-runner ecu-sim`)."""

    def __init__(self, kp, ki, kd, n, dt, limit, kb=1.0):
        self.kp, self.ki, self.kd, self.n, self.dt, self.limit, self.kb = kp, ki, kd, n, dt, limit, kb
        self.integral = 0.0
        self.filter_state = 0.0

    def update(self, e):
        p = self.kp * e
        d = self.n * (self.kd * e - self.filter_state)
        u = p + self.integral + d
        out = max(-self.limit, min(self.limit, u))
        self.filter_state += self.dt * d
        self.integral += self.dt * (self.ki * e + self.kb * (out - u))
        return out


class Ecu:
    """The control law on the sensor frames alone; `on_frame` returns the answers."""

    def __init__(self, db, base_id=0x100, dt=1e-3, gains=(1200.0, 450.0, 500.0, 20.0), limit=5000.0):
        self.db, self.shift = db, base_id - 0x100
        self.sensors = {f"SensorFeedback{c}": db.get_message_by_name(f"SensorFeedback{c}") for c in ("Front", "Rear", "Body")}
        self.requests = [db.get_message_by_name(f"ControllerRequest{i}") for i in (0, 1)]
        self.pids = [Pid(*gains, dt, limit) for _ in range(2)]
        self.counters = [0, 0]
        self.corners = {}

    def on_frame(self, can_id, data):
        msg = next((m for m in self.sensors.values() if m.frame_id + self.shift == can_id), None)
        if msg is None or len(data) != 8 or data[0] != e2e_crc(data_id(msg), data):
            self.corners.clear()  # a bad frame spoils this cycle's set
            return []
        sig = msg.decode(bytes(data), decode_choices=False)
        if msg.name != "SensorFeedbackBody":
            self.corners[msg.name] = sig
            return []
        valid = {"SensorFeedbackFront", "SensorFeedbackRear"} <= self.corners.keys()
        forces = [0.0, 0.0]
        if valid:
            # Relative error signal (eqs. 15-16): e = -suspension velocity per corner.
            for i, name in enumerate(("SensorFeedbackFront", "SensorFeedbackRear")):
                forces[i] = self.pids[i].update(-self.corners[name]["suspension_velocity_mps"])
        self.corners.clear()
        out = []
        for i, m in enumerate(self.requests):
            values = {
                "crc": 0,
                "alive_counter": self.counters[i],
                "sensor_counter": sig["alive_counter"],
                "force_request_n": round(forces[i], 2),
                "valid": int(valid),
            }
            raw = bytearray(m.encode(values, strict=True))
            raw[0] = e2e_crc(data_id(m), raw)
            self.counters[i] = (self.counters[i] + 1) & 0x0F
            out.append((m.frame_id + self.shift, bytes(raw)))
        return out


def main():
    import can
    import cantools

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--base-id", type=lambda s: int(s, 0), default=0x100)
    ap.add_argument("--period-us", type=int, default=1000, help="run.period_us of the bench")
    args = ap.parse_args()
    db = cantools.database.load_file(DBC, strict=True)
    ecu = Ecu(db, args.base_id, args.period_us * 1e-6)
    filters = [{"can_id": m.frame_id + ecu.shift, "can_mask": 0x7FF, "extended": False} for m in ecu.sensors.values()]
    with can.Bus(channel=args.channel, interface=args.interface, can_filters=filters) as bus:
        print(f"ecu.py: ready channel={args.channel} base_id={args.base_id:#x}", flush=True)
        for frame in bus:
            for can_id, data in ecu.on_frame(frame.arbitration_id, frame.data):
                bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


if __name__ == "__main__":
    main()
