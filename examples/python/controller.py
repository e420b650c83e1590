#!/usr/bin/env python3
"""A skyhook-PID controller for `rt-runner run` with `controller = "shm"`, in Python.

    pip install iceoryx2==0.10.0
    python3 examples/python/controller.py bench-configs/shm-closed-loop.toml [--cpu 1]

It speaks the wire ABI of include/halfcar_shm.h (docs/shm.md, "The wire ABI"): it reads
the same config file as the runner, computes the configuration fingerprint from it, answers
the runner's hello with its ABI version and fingerprint, then answers every sensor sample
with the force request of the same control law as controller/src/{pid,skyhook}.rs.
Exit codes as `rt-runner controller`: 0 the runner finished, 1 the runner died or vanished, 2
refused (ABI or configuration mismatch), 130 SIGINT (Ctrl-C).
"""
import argparse, ctypes, os, struct, sys, time, tomllib
import iceoryx2 as iox2

ABI_VERSION, FLAG_HELLO, FLAG_STOP, STOP_SEQ = 3, 1 << 0, 1 << 1, (1 << 64) - 1
U32, U64, F64, F2 = ctypes.c_uint32, ctypes.c_uint64, ctypes.c_double, ctypes.c_double * 2
HEADER = [("abi_version", U32), ("flags", U32), ("seq", U64), ("runner_mono_ns", U64), ("config_fingerprint", U64)]


class Sensor(ctypes.Structure):  # halfcar_sensor_feedback_sample, 208 bytes
    _fields_ = HEADER + [("body_corner_velocity_mps", F2), ("suspension_velocity_mps", F2),
                         ("body_acc_mps2", F64), ("pitch_rate_radps", F64), ("state", F64 * 8),
                         ("actuator_force_n", F2), ("measurements", F64 * 6)]
    type_name = staticmethod(lambda: "halfcar::SensorFeedbackSample.v3")


class Command(ctypes.Structure):  # halfcar_actuator_command_sample, 152 bytes
    _fields_ = HEADER + [("peer_rx_mono_ns", U64), ("peer_tx_mono_ns", U64), ("force_n", F2),
                         ("enabled", ctypes.c_uint8 * 2), ("reserved", ctypes.c_uint8 * 6), ("error_mps", F2),
                         ("p_n", F2), ("i_n", F2), ("d_n", F2), ("unsaturated_n", F2)]
    type_name = staticmethod(lambda: "halfcar::ActuatorCommandSample.v3")


# The same layouts as struct formats, for the cycle path: one C call each way.
SENSOR, COMMAND = struct.Struct("<IIQQQ22d"), struct.Struct("<IIQQQQQ2d2B6x10d")
assert (SENSOR.size, COMMAND.size) == (ctypes.sizeof(Sensor), ctypes.sizeof(Command))
# The skyhook-PID reads only the header and the velocities: the hot path copies 64 bytes of
# the 208 (the state, forces and car sensors of ABI v3 are for the state-feedback laws).
SENSOR_HOT = struct.Struct("<IIQQQ4d")


def fields(cfg):
    """The fingerprinted values, in the order of halfcar_shm_controller_fingerprint()."""
    c, a, r = cfg.get("controller", {}), cfg.get("actuator", {}), cfg.get("run", {})
    return [("controller.kp", float(c.get("kp", 1200.0))), ("controller.ki", float(c.get("ki", 450.0))),
            ("controller.kd", float(c.get("kd", 500.0))),
            ("controller.derivative_filter_n", float(c.get("derivative_filter_n", 20.0))),
            ("controller.anti_windup_kb", float(c.get("anti_windup_kb", 1.0))),
            ("actuator.max_force_n", float(a.get("max_force_n", 5000.0))),
            ("run.period_us", float(r.get("period_us", 1000))),
            ("controller.mode", float(["passive", "active"].index(c.get("mode", "active")))),
            ("controller.error_signal", float(["relative", "absolute"].index(c.get("error_signal", "relative"))))]


def fingerprint(values, tag=1):
    """FNV-1a 64 over little-endian 64-bit words: the tag, then each value's f64 bits."""
    h = 0xCBF29CE484222325
    for b in struct.pack("<Q", tag) + b"".join(struct.pack("<d", v) for v in values):
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


class Pid:
    """controller/src/pid.rs, operation for operation, so the results are bit-identical."""

    def __init__(s, kp, ki, kd, n, kb, dt):
        s.kp, s.ki, s.kd, s.n, s.kb, s.dt, s.integral, s.filt = kp, ki, kd, n, kb, dt, 0.0, 0.0

    def update(s, e, lim):
        p, d, i = s.kp * e, s.n * (s.kd * e - s.filt), s.integral
        u = p + i + d
        out = -lim if u < -lim else lim if u > lim else u
        s.filt += s.dt * d
        s.integral += s.dt * (s.ki * e + s.kb * (out - u))
        return e, p, i, d, u, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config"), ap.add_argument("--bench-id"), ap.add_argument("--cpu", type=int)
    ap.add_argument("--priority", type=int, help="SCHED_FIFO priority (default: the runner's - 1; 0: SCHED_OTHER)")
    ap.add_argument("--abi-version", type=int, default=ABI_VERSION, help="test option: claim another ABI")
    ap.add_argument("--spin-lead-us", type=int, default=300, help="spin from this long before a sample")
    o = ap.parse_args()
    with open(o.config, "rb") if o.config != "-" else sys.stdin.buffer as f:  # "-": TOML on stdin
        cfg = tomllib.load(f)
    bench = o.bench_id or cfg.get("run", {}).get("bench_id", "bench0")
    law = cfg.get("controller", {}).get("law", "skyhook_pid")
    if law != "skyhook_pid":  # the runner would refuse the fingerprint; say why first
        print(f"controller.py: refused: `controller.law` = \"{law}\": this example implements the skyhook-PID "
              f"only (`rt-runner controller` serves every law)", file=sys.stderr)
        return 2
    fl = fields(cfg)
    v = [x for _, x in fl]
    fp, lim, period_ns, lead_ns = fingerprint(v), v[5], int(v[6]) * 1000, o.spin_lead_us * 1000
    active, relative = v[7] == 1.0, v[8] == 0.0
    pids = [Pid(*v[:5], v[6] * 1e-6) for _ in range(2)]  # dt as the runner computes it
    if o.cpu is not None:
        os.sched_setaffinity(0, {o.cpu})
    sched = cfg.get("scheduling", {})  # like `rt-runner controller`: the runner's policy, one below
    prio = o.priority if o.priority is not None else (
        max(1, sched.get("priority", 80) - 1) if sched.get("policy", "fifo") != "other" else 0)
    try:
        if prio:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except PermissionError:
        print(f"controller.py: SCHED_FIFO {prio} refused; running SCHED_OTHER", file=sys.stderr)
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = (iox2.NodeBuilder.new().name(iox2.NodeName.new(f"halfcar-controller-{bench}"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc))

    def open_service(name, t, t0=time.monotonic()):
        while True:  # the runner creates the services: wait for it
            try:
                return node.service_builder(iox2.ServiceName.new(f"halfcar/{bench}/{name}")).publish_subscribe(t).open()
            except iox2.PublishSubscribeOpenError as e:
                if time.monotonic() - t0 > 30 or "IncompatibleTypes" in repr(e):
                    sys.exit(f"controller.py: cannot open halfcar/{bench}/{name}: {e!r}")
                time.sleep(0.01)

    sub = open_service("controller/sensor", Sensor).subscriber_builder().create()
    pub = open_service("controller/command", Command).publisher_builder().create()
    now = lambda: time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    served, expect, last = 0, None, time.monotonic()
    buf = bytearray(COMMAND.size)
    cmd = Command.from_buffer(buf)  # the cycle answer, packed in place
    runner = f"halfcar-runner-{bench}"

    def runner_alive():
        for st in iox2.Node.list(iox2.ServiceType.Ipc, iox2.config.global_config()):
            if isinstance(st, iox2.NodeState.Alive) and st._0.details and st._0.details.name.as_str() == runner:
                return True
        return False

    slots = [(k, i) for k in ("force_n", "error_mps", "p_n", "i_n", "d_n", "unsaturated_n") for i in (0, 1)]

    def answer(s, flags, seq, values=()):  # a hello carries our values in the PID fields
        a = Command(abi_version=o.abi_version, flags=flags, seq=seq, runner_mono_ns=s.runner_mono_ns,
                    config_fingerprint=fp, peer_rx_mono_ns=rx)
        for (k, i), x in zip(slots, values):
            getattr(a, k)[i] = x
        a.peer_tx_mono_ns = now()
        pub.send_copy(a)

    try:
        while True:
            if expect is not None and now() < expect - lead_ns:  # sleep, then spin near the sample
                time.sleep(max(0.0, (expect - lead_ns - now()) * 1e-9))
            sample = sub.receive()
            if sample is None:
                if expect is not None and now() > expect + period_ns:
                    expect = None  # the runner is late (a ramp-down): poll gently until it is back
                if expect is None:
                    time.sleep(0.0001)
                if time.monotonic() - last > 1.0:  # a silence: is the runner's node still alive?
                    if not runner_alive():
                        print(f"controller.py: error: the runner of bench '{bench}' is gone: no sample for "
                              f"{time.monotonic() - last:.1f} s and no live node {runner}; served {served}", file=sys.stderr)
                        return 1
                    last = time.monotonic()
                continue
            rx = now()
            _, flags, seq, stamp, _, bf, br, sf, sr = SENSOR_HOT.unpack(ctypes.string_at(sample.payload_ptr, SENSOR_HOT.size))
            if flags & (FLAG_HELLO | FLAG_STOP):
                raw = ctypes.string_at(sample.payload_ptr, SENSOR.size)
            del sample
            if not flags & (FLAG_HELLO | FLAG_STOP):  # a cycle: the hot path
                e = (-sf, -sr) if relative else (-bf, -br)
                t = [pids[0].update(e[0], lim), pids[1].update(e[1], lim)] if active else [(0.0,) * 6] * 2
                (e0, p0, i0, d0, u0, f0), (e1, p1, i1, d1, u1, f1) = t
                COMMAND.pack_into(buf, 0, o.abi_version, 0, seq, stamp, fp, rx, now(), f0, f1, 1, 1,
                                  e0, e1, p0, p1, i0, i1, d0, d1, u0, u1)
                pub.send_copy(cmd)
                served += 1
                expect, last = stamp + period_ns, time.monotonic()
                continue
            s = Sensor.from_buffer_copy(raw)
            last = time.monotonic()
            if s.flags & FLAG_STOP:
                answer(s, FLAG_STOP, STOP_SEQ)
                print(f"controller.py: bench '{bench}': the runner finished; served {served} cycles", file=sys.stderr)
                return 0
            if s.flags & FLAG_HELLO:
                answer(s, FLAG_HELLO, s.seq, v)
                why = None
                if s.abi_version != o.abi_version:
                    why = f"the runner speaks shm wire ABI version {s.abi_version}, this client version {o.abi_version}"
                elif s.config_fingerprint != fp:  # the runner's hello carries its first 23 values
                    theirs = [*s.body_corner_velocity_mps, *s.suspension_velocity_mps, s.body_acc_mps2,
                              s.pitch_rate_radps, *s.state, *s.actuator_force_n, *s.measurements,
                              struct.unpack("<d", struct.pack("<Q", s.runner_mono_ns))[0]]
                    diff = [f"`{k}` = {t} in the runner, {x} here" for (k, x), t in zip(fl, theirs) if x != t]
                    why = "the runner uses a different configuration: " + (
                        diff[0] if diff else f"fingerprint {s.config_fingerprint:016x} there, {fp:016x} here")
                if why:
                    time.sleep(0.2)  # let the runner read our answer before our publisher goes
                    print(f"controller.py: bench '{bench}': refused: {why}", file=sys.stderr)
                    return 2
                continue
    except KeyboardInterrupt:
        print(f"controller.py: bench '{bench}': stopped by a signal; served {served} cycles", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
