"""Import and analysis of a long TDMS recording: wall time and peak memory.

Writes a 10-minute running test at 47 kHz as LabVIEW writes it (float64 samples, one
segment per second, wf_increment), then measures, each in its own process:

- baseline: the interpreter with pamrig's and npTDMS's modules imported, nothing read;
- npTDMS reading the channel whole (``TdmsFile.read``: the recording once in memory);
- ``pamrig import`` (which analyses the file it writes, as it always does);
- ``pamrig analyze`` of the imported run file alone;
- ``pamrig export --to mat`` (v7.3, chunked) and, for comparison, ``--mat-version 5``
  (scipy.io.savemat, which needs each array whole) of the same run.

Peak memory is the process's maximum resident set size. Targets (issue 13): import and
analysis under 5 s and under the signal's size in memory (the samples in float64).

    python benchmarks/import_speed.py [--minutes 10] [--repeat 3]
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.knowns import NOISE_RPM, OFFSET_RPM, running_speed  # noqa: E402  (the tests' known answer)
from bench_args import Parser, count, positive  # noqa: E402  (benchmarks/, beside this script)
FS = 47000.0
RPM_PER_VOLT = 713.0


def write_tdms(path: Path, minutes: float) -> int:
    from nptdms import ChannelObject, TdmsWriter
    n = int(minutes * 60 * FS)
    t_off = minutes * 60 - 5.0
    rng = np.random.default_rng(0)
    props = {"unit_string": "V", "wf_increment": 1.0 / FS, "wf_start_offset": 0.0}
    seg = int(FS)
    with TdmsWriter(path) as w:
        for a in range(0, n, seg):
            t = np.arange(a, min(n, a + seg)) / FS
            rpm = running_speed(t, t_off=t_off) + OFFSET_RPM + rng.normal(0.0, NOISE_RPM, t.size)
            w.write_segment([ChannelObject("Tacho", "ai0", rpm / RPM_PER_VOLT, properties=props)])
    return n


def measure(cmd: list[str], cwd: Path) -> tuple[float, float, float, str]:
    """Wall time [s], CPU time [s], peak RSS [MB] and output of one child process."""
    code = ("import resource, subprocess, sys, time; t0 = time.perf_counter(); "
            "r = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
            "dt = time.perf_counter() - t0; u = resource.getrusage(resource.RUSAGE_CHILDREN); "
            "print(f'{dt} {u.ru_utime + u.ru_stime} {u.ru_maxrss / 1024}'); print(r.stdout + r.stderr, end=''); "
            "sys.exit(r.returncode)")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", code, *cmd], cwd=cwd, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stdout}{r.stderr}")
    first, _, rest = r.stdout.partition("\n")
    dt, cpu, mb = map(float, first.split())
    return dt, cpu, mb, rest


def main() -> None:
    ap = Parser()
    ap.add_argument("--minutes", type=positive, default=10.0)
    ap.add_argument("--repeat", type=count, default=3)
    args = ap.parse_args()
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "p7a15sp86v1.tdms"
        t0 = time.perf_counter()
        n = write_tdms(src, args.minutes)
        signal_mb = n * 8 / 2**20
        print(f"recording: {args.minutes:g} min at {FS:g} Hz = {n} samples, float64 in the TDMS: "
              f"{signal_mb:.0f} MB (file {src.stat().st_size / 2**20:.0f} MB, written in "
              f"{time.perf_counter() - t0:.1f} s)")
        rows = {}

        def run(label, cmd, each=None):
            times, cpus, mems, out = [], [], [], ""
            for i in range(args.repeat):
                if each:
                    each(i)
                dt, cpu, mb, out = measure(cmd(i), tmp)
                times.append(dt)
                cpus.append(cpu)
                mems.append(mb)
            rows[label] = (statistics.median(times), statistics.median(cpus), max(mems))
            return out

        run("baseline (imports only)", lambda i: [py, "-c", "import pamrig.cli, pamrig.importers, pamrig.analyze, "
                                                   "nptdms, numpy, scipy.signal, h5py"])
        run("npTDMS reads it whole", lambda i: [py, "-c", f"import nptdms; d = nptdms.TdmsFile.read({str(src)!r})"
                                                 "['Tacho']['ai0'][:]; print(d.nbytes)"])
        out = run("pamrig import + analysis", lambda i: [py, "-m", "pamrig", "import", str(src), "--name",
                                                          "p7a15sp86", "--out", f"runs{i}"])
        print("pamrig import says:\n  " + out.strip().replace("\n", "\n  "))
        h5 = tmp / "runs0" / "p7a15sp86v1.h5"
        out = run("pamrig analyze (the run file)", lambda i: [py, "-m", "pamrig", "analyze", str(h5)])
        run("pamrig export --to mat (v7.3, chunked)",
            lambda i: [py, "-m", "pamrig", "export", str(h5), "--to", "mat", "--out", f"x{i}.mat"],
            each=lambda i: (tmp / f"x{i}.mat").unlink(missing_ok=True))
        run("pamrig export --to mat --mat-version 5",
            lambda i: [py, "-m", "pamrig", "export", str(h5), "--to", "mat", "--mat-version", "5",
                       "--out", f"y{i}.mat"],
            each=lambda i: (tmp / f"y{i}.mat").unlink(missing_ok=True))
        base_t, base_c, base_m = rows["baseline (imports only)"]
        print(f"\n{'':40} {'wall [s]':>9} {'CPU [s]':>8} {'CPU - base':>10} {'peak RSS [MB]':>14} "
              f"{'RSS - base':>11}   (medians of {args.repeat}, max RSS)")
        for label, (t, c, m) in rows.items():
            print(f"{label:40} {t:9.2f} {c:8.2f} {c - base_c:10.2f} {m:14.0f} {m - base_m:11.0f}")
        t_imp, c_imp, m_imp = rows["pamrig import + analysis"]
        t_np, c_np, m_np = rows["npTDMS reads it whole"]
        print(f"\nimport + analysis: {t_imp:.2f} s wall, {c_imp:.2f} s CPU (target < 5 s), {m_imp:.0f} MB peak RSS "
              f"= {m_imp / signal_mb:.2f} x the signal's {signal_mb:.0f} MB (target < 1); "
              f"above the baseline's imports: {m_imp - base_m:.0f} MB")
        print(f"against npTDMS reading the channel whole: {c_imp / c_np:.2f} x its CPU time, "
              f"{(m_imp - base_m) / max(1.0, m_np - base_m):.2f} x its memory above the baseline")
        print(f"(run file {h5.stat().st_size / 2**20:.0f} MB; CPU: {os.cpu_count()} cores, "
              f"load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
