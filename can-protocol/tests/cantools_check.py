#!/usr/bin/env python3
"""Cross-check the Rust `can-protocol` layout against bench-configs/halfcar.dbc
using cantools. Driven by can-protocol/tests/dbc_cantools.rs; needs
`python3 -m pip install cantools`.

Usage:
  cantools_check.py --dbc DBC --layout LAYOUT.jsonl --rust-frames FRAMES.jsonl \
                    --out PY_FRAMES.txt [--cases N]

1. LAYOUT.jsonl (one JSON object per message, written by Rust from
   `can_protocol::layout::MESSAGES`) must match the DBC exactly: message set,
   IDs, DLC, sender/receivers, E2E_DataID attribute, and per signal the start
   bit, length, byte order, signedness, factor, offset, min, max, unit and
   value table.
2. FRAMES.jsonl (frames encoded by the Rust encoder, with the physical values
   that were encoded) is decoded with cantools; every signal must equal the
   encoded physical value within half an LSB, and the CRC byte must equal an
   independent Python CRC-8 SAE J1850 over the DBC's E2E_DataID and bytes 1..7.
3. Frames are encoded with cantools from physical values (extremes, zero,
   negatives, random off-grid values), with the CRC computed here, and written
   to PY_FRAMES.txt as `name id hexdata sig=value ...` for the Rust side to
   decode and compare.

Always prints one line `cantools_check: counts rust_frames=T rust_frames_ok=N
py_frames=M` (T frames read, N of them decoded by cantools without any
mismatch, M frames encoded and written) for the Rust side to assert on.
Exits non-zero with a list of every mismatch.
"""

import argparse
import json
import math
import random
import sys

try:
    import cantools
except ImportError:  # pragma: no cover - reported to the Rust test
    sys.stderr.write(
        "cantools_check.py: Python package `cantools` is missing: "
        "run `python3 -m pip install cantools`\n"
    )
    sys.exit(3)

E2E_SIGNALS = ("crc", "alive_counter")

# Flag pairs (a, b) where a = 1 requires b = 1: HydraulicPressure in Rust
# (pressure_off without pressure_low is undefined and fails to decode).
REQUIRES = (("pressure_off", "pressure_low"),)


def crc8_sae_j1850(data, reg=0xFF):
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xorout 0xFF, not reflected."""
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ 0xFF


def e2e_crc(data_id, payload):
    return crc8_sae_j1850(bytes([data_id & 0xFF, data_id >> 8]) + bytes(payload[1:8]))


def close(a, b, rel=1e-12, abs_=1e-15):
    return math.isclose(float(a), float(b), rel_tol=rel, abs_tol=abs_)


class Checker:
    def __init__(self):
        self.errors = []

    def fail(self, msg):
        self.errors.append(msg)

    def expect(self, cond, msg):
        if not cond:
            self.fail(msg)
        return cond


def data_id_of(msg):
    attr = msg.dbc.attributes.get("E2E_DataID") if msg.dbc is not None else None
    return None if attr is None else int(attr.value)


def half_lsb(sig):
    return abs(sig.scale) / 2.0 * (1.0 + 1e-9) + 1e-12


def check_layout(db, layout, ck):
    dbc_names = {m.name for m in db.messages}
    rust_names = {m["name"] for m in layout}
    ck.expect(
        dbc_names == rust_names,
        f"message set differs: only in DBC {sorted(dbc_names - rust_names)}, "
        f"only in Rust {sorted(rust_names - dbc_names)}",
    )
    ck.expect(
        sorted(n.name for n in db.nodes) == ["Ecu", "Rig", "Runner"],
        f"DBC nodes {[n.name for n in db.nodes]} != [Ecu, Rig, Runner]",
    )
    for a, b in REQUIRES:
        with_a = [m for m in db.messages if a in {s.name for s in m.signals}]
        ck.expect(with_a, f"constraint {a} -> {b}: no DBC message has {a} (renamed?)")
        for m in with_a:
            ck.expect(b in {s.name for s in m.signals}, f"{m.name}: has {a} but not {b}")
    for rm in layout:
        name = rm["name"]
        try:
            m = db.get_message_by_name(name)
        except KeyError:
            continue
        where = f"{name}"
        ck.expect(m.frame_id == rm["id"], f"{where}: id DBC {m.frame_id:#x} != Rust {rm['id']:#x}")
        ck.expect(not m.is_extended_frame, f"{where}: must be a standard (11-bit) frame")
        ck.expect(m.length == rm["dlc"], f"{where}: DLC DBC {m.length} != Rust {rm['dlc']}")
        ck.expect(m.senders == [rm["sender"]], f"{where}: sender DBC {m.senders} != Rust {rm['sender']}")
        ck.expect(
            data_id_of(m) == rm["data_id"],
            f"{where}: E2E_DataID DBC {data_id_of(m)} != Rust {rm['data_id']}",
        )
        ck.expect(not m.is_multiplexed(), f"{where}: must not be multiplexed")
        dsigs = {s.name: s for s in m.signals}
        rsigs = {s["name"]: s for s in rm["signals"]}
        ck.expect(
            set(dsigs) == set(rsigs),
            f"{where}: signal set differs: only in DBC {sorted(set(dsigs) - set(rsigs))}, "
            f"only in Rust {sorted(set(rsigs) - set(dsigs))}",
        )
        for sname, rs in rsigs.items():
            ds = dsigs.get(sname)
            if ds is None:
                continue
            w = f"{name}.{sname}"
            ck.expect(ds.start == rs["start"], f"{w}: start bit DBC {ds.start} != Rust {rs['start']}")
            ck.expect(ds.length == rs["length"], f"{w}: length DBC {ds.length} != Rust {rs['length']}")
            ck.expect(ds.byte_order == "little_endian", f"{w}: byte order {ds.byte_order}, want little_endian")
            ck.expect(ds.is_signed == rs["signed"], f"{w}: signed DBC {ds.is_signed} != Rust {rs['signed']}")
            ck.expect(not ds.is_float, f"{w}: must be an integer signal")
            ck.expect(close(ds.scale, rs["factor"]), f"{w}: factor DBC {ds.scale} != Rust {rs['factor']}")
            ck.expect(close(ds.scale * rs["per_unit"], 1.0), f"{w}: per_unit {rs['per_unit']} != 1/factor")
            ck.expect(ds.offset == 0, f"{w}: offset DBC {ds.offset} != 0")
            ck.expect(
                ds.minimum is not None and close(ds.minimum, rs["min"]),
                f"{w}: min DBC {ds.minimum} != Rust {rs['min']}",
            )
            ck.expect(
                ds.maximum is not None and close(ds.maximum, rs["max"]),
                f"{w}: max DBC {ds.maximum} != Rust {rs['max']}",
            )
            ck.expect(
                close(rs["raw_min"] * ds.scale, ds.minimum if ds.minimum is not None else math.nan)
                and close(rs["raw_max"] * ds.scale, ds.maximum if ds.maximum is not None else math.nan),
                f"{w}: DBC [min|max] is not [raw_min*factor|raw_max*factor]",
            )
            ck.expect((ds.unit or "") == rs["unit"], f"{w}: unit DBC {ds.unit!r} != Rust {rs['unit']!r}")
            dchoices = {int(k): str(v) for k, v in (ds.choices or {}).items()}
            rchoices = {int(k): str(v) for k, v in rs["choices"]}
            ck.expect(dchoices == rchoices, f"{w}: value table DBC {dchoices} != Rust {rchoices}")
            receivers = ds.receivers
            ck.expect(
                receivers == [rm["receiver"]],
                f"{w}: receivers DBC {receivers} != Rust [{rm['receiver']}]",
            )


def check_rust_frames(db, frames, ck):
    """Returns how many frames cantools decoded with no mismatch at all."""
    n = 0
    for line_no, fr in enumerate(frames, 1):
        errors_before = len(ck.errors)
        where = f"rust frame #{line_no} ({fr['name']} {fr['id']:#x}, data {fr['data']})"
        try:
            m = db.get_message_by_frame_id(fr["id"])
        except KeyError:
            ck.fail(f"{where}: id not in DBC")
            continue
        ck.expect(m.name == fr["name"], f"{where}: DBC name for id is {m.name}")
        data = bytes.fromhex(fr["data"])
        if not ck.expect(len(data) == 8, f"{where}: {len(data)} data bytes, want 8"):
            continue
        try:
            decoded = m.decode(data, decode_choices=False, scaling=True)
        except Exception as e:  # noqa: BLE001 - report, keep going
            ck.fail(f"{where}: cantools cannot decode: {type(e).__name__}: {e}")
            continue
        ck.expect(
            set(decoded) == set(fr["signals"]),
            f"{where}: signals decoded by cantools {sorted(decoded)} != written by Rust {sorted(fr['signals'])}",
        )
        for s in m.signals:
            if s.name not in fr["signals"]:
                continue
            want = fr["signals"][s.name]
            got = decoded[s.name]
            ck.expect(
                abs(float(got) - float(want)) <= half_lsb(s),
                f"{where}: {s.name}: cantools decoded {got!r}, Rust encoded {want!r} "
                f"(tolerance {half_lsb(s)!r})",
            )
            ck.expect(
                s.minimum <= got <= s.maximum,
                f"{where}: {s.name}: decoded {got!r} outside DBC range [{s.minimum}, {s.maximum}]",
            )
        did = data_id_of(m)
        if did is not None:
            crc = e2e_crc(did, data)
            ck.expect(
                data[0] == crc and decoded.get("crc") == crc,
                f"{where}: CRC byte {data[0]:#04x} (cantools crc={decoded.get('crc')}) "
                f"!= Python CRC-8 SAE J1850 {crc:#04x} over E2E_DataID {did:#06x}",
            )
        if len(ck.errors) == errors_before:
            n += 1
    return n


def gen_value(sig, mode, rng):
    lo, hi = sig.minimum, sig.maximum
    integer = sig.scale == 1 and sig.offset == 0
    if mode == "min":
        return int(lo) if integer else lo
    if mode == "max":
        return int(hi) if integer else hi
    if mode == "zero":
        return 0
    if integer:
        return rng.randint(int(lo), int(hi))
    if mode == "neg":
        return rng.uniform(lo, 0.0)
    if mode == "grid":
        return rng.randint(round(lo / sig.scale), round(hi / sig.scale)) * sig.scale
    # Off-grid, anywhere in range (cantools rounds to the nearest raw value).
    v = rng.uniform(lo, hi)
    return min(max(v, lo), hi)


def make_py_frames(db, cases, ck):
    rng = random.Random(0x5EED_CA11)
    lines = []
    modes = ["min", "max", "zero"] + ["neg", "grid", "rand", "rand"] * cases
    modes = modes[:cases]
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        did = data_id_of(m)
        for i, mode in enumerate(modes):
            values = {}
            for s in m.signals:
                if s.name in E2E_SIGNALS:
                    continue
                values[s.name] = gen_value(s, mode, rng)
            for a, b in REQUIRES:
                if values.get(a) == 1 and b in values:
                    values[b] = 1
            values["alive_counter"] = (15 if mode == "max" else i) % 16
            values["crc"] = 0
            try:
                raw = m.encode(values, scaling=True, strict=True)
                values["crc"] = e2e_crc(did or 0, raw)
                data = m.encode(values, scaling=True, strict=True)
            except Exception as e:  # noqa: BLE001 - report, keep going
                ck.fail(f"{m.name}: cantools cannot encode {values}: {type(e).__name__}: {e}")
                continue
            ck.expect(e2e_crc(did, data) == data[0], f"{m.name}: CRC patching failed")
            sigs = " ".join(f"{k}={values[k]!r}" for k in sorted(values))
            lines.append(f"{m.name} {m.frame_id} {data.hex()} {sigs}")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--layout", required=True)
    ap.add_argument("--rust-frames", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", type=int, default=40)
    args = ap.parse_args()

    ck = Checker()
    ck.expect(crc8_sae_j1850(b"123456789") == 0x4B, "Python CRC-8 self-test failed")
    db = cantools.database.load_file(args.dbc, database_format="dbc", strict=True)
    with open(args.layout, encoding="utf-8") as f:
        layout = [json.loads(line) for line in f if line.strip()]
    with open(args.rust_frames, encoding="utf-8") as f:
        frames = [json.loads(line) for line in f if line.strip()]

    check_layout(db, layout, ck)
    n_rust = check_rust_frames(db, frames, ck)
    py_lines = make_py_frames(db, args.cases, ck)
    with open(args.out, "w", encoding="utf-8") as f:
        f.write("\n".join(py_lines) + "\n")
    print(f"cantools_check: counts rust_frames={len(frames)} rust_frames_ok={n_rust} py_frames={len(py_lines)}")

    if ck.errors:
        for e in ck.errors:
            print(f"MISMATCH: {e}")
        print(f"cantools_check: {len(ck.errors)} mismatches (cantools {cantools.__version__})")
        return 1
    n_sigs = sum(len(m.signals) for m in db.messages)
    print(
        f"cantools_check: OK (cantools {cantools.__version__}): layout of {len(layout)} messages / "
        f"{n_sigs} signals matches the DBC; {n_rust} Rust-encoded frames decoded by cantools; "
        f"{len(py_lines)} cantools-encoded frames written"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
