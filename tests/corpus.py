"""Damaged and hostile run files, generated: truncations, bit flips, wrong types, missing parts.

Used by tests/test_faults.py and benchmarks/faults.py. :func:`base_file` writes a small
but realistic running-test file (a synthetic tacho: acceleration, a steady speed with
its ripple, a run-out that rings down) through pamrig's own writer; every damaged file
is made from a copy of it. Each corpus entry is ``(label, path, kind)`` where ``kind``
says what a reader may do with it: ``"refuse"`` (one line, exit 1), ``"same"`` (read,
with the base file's figures: the damage is one pamrig must see through, e.g. a tacho
in millivolts), or ``"any"`` (either, but no traceback and no hang: a flipped bit in
the raw samples is data as far as any reader can tell); ``"close"``: as ``"same"`` within
2 % (the tacho quantised to whole millivolts).
"""

from __future__ import annotations

import random
import shutil
from pathlib import Path

import h5py
import numpy as np

from pamrig.runfile import RunWriter, SignalSpec

RATE = 47000.0
KN = 713.0


def synthetic_tacho(rate: float = RATE, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Tacho volts of a running test and its event times: start, steady, switch-off."""
    rng = np.random.default_rng(seed)
    t_start, t_steady, t_off, t_end = 0.1, 0.6, 1.6, 3.0
    t = np.arange(int(t_end * rate)) / rate
    omega = np.zeros_like(t)
    acc = (t >= t_start) & (t < t_off)
    omega[acc] = 850.0 * (1 - np.exp(-(t[acc] - t_start) / 0.1))
    # the ripple: two switchings per revolution
    omega[acc] += 45.0 * np.sin(2 * np.pi * 2 * (850.0 / 60.0) * (t[acc] - t_start)) * (omega[acc] / 850.0)
    ro = t >= t_off
    tau = t[ro] - t_off
    omega[ro] = 850.0 * np.exp(-tau / 0.05) + 150.0 * np.exp(-0.5 * tau) * np.sin(2 * np.pi * 4.3 * tau)
    volts = omega / KN + rng.normal(0, 0.002, t.size)
    return volts.astype("<f4"), {"start": t_start, "steady": t_steady, "switch_off": t_off}


def base_file(path: Path, *, n_samples: int | None = None) -> Path:
    volts, ev = synthetic_tacho()
    if n_samples is not None:
        volts = volts[:n_samples]
    w = RunWriter(path, name="p7a15sp86v1", protocol="running", rig="motor", backend="sim",
                  parameters={"pressure_bar": 7.0, "setting": 1.5, "spindle_pct": 86, "version": 1, "seed": 1},
                  config={"backend": "sim"},
                  signals=[SignalSpec("tacho_v", "V", RATE, attrs=(("rpm_per_volt", KN),))],
                  pamrig_version="test")
    block = 4700
    events = sorted([(ev["start"], "start", "optocoupler supply on"), (ev["steady"], "phase", "steady"),
                     (ev["steady"] - 0.01, "steady", "mean 850 rpm"),
                     (ev["switch_off"], "switch_off", "optocoupler supply off"),
                     (ev["switch_off"], "phase", "run-out")])
    for a in range(0, len(volts), block):
        w.append_block(volts[a:a + block][None, :].astype(float))
        while events and events[0][0] * RATE <= a + block:
            t, kind, detail = events.pop(0)
            w.append_event(t, kind, detail)
    for t, kind, detail in events:
        w.append_event(t, kind, detail)
    w.close("complete")
    return path


def _copy(base: Path, out: Path, label: str) -> Path:
    p = out / f"{label}.h5"
    shutil.copyfile(base, p)
    return p


def _edit(base: Path, out: Path, label: str, fn) -> Path:
    p = _copy(base, out, label)
    with h5py.File(p, "r+") as f:
        fn(f)
    return p


def _replace(f, path: str, data, **attrs) -> None:
    old = dict(f[path].attrs)
    del f[path]
    ds = f.create_dataset(path, data=data)
    for k, v in {**old, **attrs}.items():
        ds.attrs[k] = v


def typed_mutations(base: Path, out: Path) -> list[tuple[str, Path, str]]:
    """Files with wrong types, values or parts; each with what a reader must do."""
    tacho = lambda f: f["signals/tacho_v"][...]  # noqa: E731
    m = []

    def add(label, fn, kind="refuse"):
        m.append((label, _edit(base, out, label, fn), kind))

    add("parameters-not-json", lambda f: f.attrs.__setitem__("parameters", "{not json"))
    add("parameters-a-list", lambda f: f.attrs.__setitem__("parameters", "[1, 2]"))
    add("config-not-json", lambda f: f.attrs.__setitem__("config", "}"))
    for rate in (-1.0, 0.0, 1e12, float("nan")):
        add(f"rate-{rate:g}", lambda f, r=rate: f["signals/tacho_v"].attrs.__setitem__("sample_rate_hz", r))
    add("rate-string", lambda f: f["signals/tacho_v"].attrs.__setitem__("sample_rate_hz", "47000"))
    add("rate-missing", lambda f: f["signals/tacho_v"].attrs.__delitem__("sample_rate_hz"))
    add("kn-zero", lambda f: f["signals/tacho_v"].attrs.__setitem__("rpm_per_volt", 0.0))
    add("kn-string", lambda f: f["signals/tacho_v"].attrs.__setitem__("rpm_per_volt", "713"))
    add("kn-missing", lambda f: f["signals/tacho_v"].attrs.__delitem__("rpm_per_volt"))
    add("units-rpm", lambda f: f["signals/tacho_v"].attrs.__setitem__("units", "rpm"))
    add("units-missing", lambda f: f["signals/tacho_v"].attrs.__delitem__("units"))
    add("tacho-int32-volts", lambda f: _replace(f, "signals/tacho_v", np.round(tacho(f)).astype("<i4")))
    add("tacho-int32-mV", lambda f: _replace(f, "signals/tacho_v", np.round(tacho(f) * 1000).astype("<i4"),
                                             units="mV"), kind="close")
    add("tacho-float-mV", lambda f: _replace(f, "signals/tacho_v", (tacho(f).astype("<f8") * 1000), units="mV"),
        kind="same")
    add("tacho-2d", lambda f: _replace(f, "signals/tacho_v", tacho(f)[:-(len(tacho(f)) % 2) or None].reshape(-1, 2)))
    add("tacho-strings", lambda f: _replace(f, "signals/tacho_v", np.array([b"1.0"] * 100)))
    add("tacho-0-samples", lambda f: _replace(f, "signals/tacho_v", np.zeros(0, "<f4")), kind="any")
    add("tacho-1-sample", lambda f: _replace(f, "signals/tacho_v", np.zeros(1, "<f4")), kind="any")
    add("tacho-nan", lambda f: f["signals/tacho_v"].__setitem__(slice(50000, 50001), np.nan))
    add("tacho-1e30", lambda f: f["signals/tacho_v"].__setitem__(slice(60000, 60001), 1e30))
    add("tacho-missing", lambda f: f["signals"].__delitem__("tacho_v"))
    add("signals-missing", lambda f: f.__delitem__("signals"))
    add("signals-a-dataset", lambda f: (f.__delitem__("signals"), f.create_dataset("signals", data=[1.0])))
    add("events-missing", lambda f: f.__delitem__("events"), kind="any")
    add("events-other-fields", lambda f: (f.__delitem__("events"),
                                          f.create_dataset("events", data=np.zeros(3, [("a", "<i4"), ("b", "<f8")]))))
    add("events-plain-numbers", lambda f: (f.__delitem__("events"), f.create_dataset("events", data=[1.0, 2.0])))
    add("event-time-nan", lambda f: f["events"].__setitem__(0, (np.nan, b"start", b"x")))
    add("status-bogus", lambda f: f.attrs.__setitem__("status", "exploded"))
    add("status-number", lambda f: f.attrs.__setitem__("status", 3))
    add("name-array", lambda f: f.attrs.__setitem__("name", np.arange(3)))
    add("format-other", lambda f: f.attrs.__setitem__("format", "someone-else"))
    add("format-missing", lambda f: f.attrs.__delitem__("format"))
    add("format-version-2", lambda f: f.attrs.__setitem__("format_version", 2))
    add("format-version-text", lambda f: f.attrs.__setitem__("format_version", "1"))
    add("format-version-1.5", lambda f: f.attrs.__setitem__("format_version", 1.5))
    add("protocol-missing", lambda f: f.attrs.__delitem__("protocol"))
    add("unwritten-1e12-samples", lambda f: f["signals/tacho_v"].resize((10**12,)))
    add("html-in-name", lambda f: f.attrs.__setitem__("name", "<script>alert(1)</script>"), kind="same")
    add("no-start-event", lambda f: _replace(f, "events", f["events"][...][[r["kind"] != b"start"
                                                                          for r in f["events"][...]]]),
        kind="any")
    return m


def truncations(base: Path, out: Path, n: int = 24, seed: int = 0) -> list[tuple[str, Path, str]]:
    """The file cut at ``n`` offsets: the first bytes densely, then across the whole file."""
    data = base.read_bytes()
    rng = random.Random(seed)
    offsets = {0, 1, 7, 8, 47, 48, 100, 1024, 3000, len(data) // 10, len(data) // 2, len(data) - 1}
    while len(offsets) < n:
        offsets.add(rng.randrange(1, len(data)))
    m = []
    for off in sorted(offsets)[:n]:
        p = out / f"truncated-{off}.h5"
        p.write_bytes(data[:off])
        m.append((f"truncated at {off} of {len(data)}", p, "refuse"))
    return m


def bit_flips(base: Path, out: Path, n: int = 24, seed: int = 0) -> list[tuple[str, Path, str]]:
    """One bit flipped per file: half in the metadata at the start, half anywhere."""
    data = base.read_bytes()
    rng = random.Random(seed)
    m = []
    for k in range(n):
        off = rng.randrange(0, min(len(data), 8192)) if k % 2 == 0 else rng.randrange(len(data))
        bit = rng.randrange(8)
        b = bytearray(data)
        b[off] ^= 1 << bit
        p = out / f"flip-{off}-{bit}.h5"
        p.write_bytes(bytes(b))
        m.append((f"bit {bit} of byte {off} flipped", p, "any"))
    return m


def hostile(out: Path) -> list[tuple[str, Path, str]]:
    """Files that are not run files at all."""
    m = []
    p = out / "empty.h5"
    p.write_bytes(b"")
    m.append(("empty", p, "refuse"))
    p = out / "text.h5"
    p.write_text("not a run file\n")
    m.append(("text", p, "refuse"))
    p = out / "foreign.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.arange(10)
    m.append(("foreign HDF5", p, "refuse"))
    p = out / "signature-only.h5"
    p.write_bytes(b"\x89HDF\r\n\x1a\n")
    m.append(("signature only", p, "refuse"))
    p = out / "random.h5"
    p.write_bytes(b"\x89HDF\r\n\x1a\n" + random.Random(1).randbytes(4000))
    m.append(("signature and noise", p, "refuse"))
    return m


def corpus(out: Path, n_truncations: int = 24, n_flips: int = 24, seed: int = 0):
    """The base file and every damaged one; returns ``(base, [(label, path, kind), ...])``."""
    out.mkdir(parents=True, exist_ok=True)
    base = base_file(out / "base.h5")
    return base, (typed_mutations(base, out) + truncations(base, out, n_truncations, seed)
                  + bit_flips(base, out, n_flips, seed) + hostile(out))
