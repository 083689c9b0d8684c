"""``evsort bench readers``: reading speed per format, next to peer libraries, and memory growth.

For every format it can produce (a registered writer, or an encoder the format
module offers for benchmarks) the command writes a synthetic recording into a
temporary folder; with ``../shared/data/real`` present the real samples are
read too. Each file is read to the end by evsort's reader and by the peers that
read that format — dv-processing (AEDAT4), expelliarmus and faery (EVT2, EVT3,
DAT) — in the same run, best of ``--repeat``.

Memory: a file and one 10× longer (synthetic) are streamed in fresh processes;
the ``mem_x10`` column is the ratio of their peak memory above the process's
baseline (traced numpy/Python allocations, and resident-set growth).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from importlib import import_module
from pathlib import Path

import typer

from evsort.inspection.bench import BenchRow, best_of, emit
from evsort.inspection.errors import ConfigError, EvsortError

#: Peers measured per format name, by the order they are tried.
PEER_FORMATS = {"aedat4": ("dv-processing",), "evt2": ("expelliarmus", "faery"), "evt3": ("expelliarmus", "faery"), "dat": ("expelliarmus", "faery")}

_REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


# evsort and the peers -----------------------------------------------------------------
def time_evsort(path: Path, fmt: str | None, repeat: int) -> BenchRow:
    from evsort.inspection.io import open_recording

    def run() -> int:
        n = 0
        with open_recording(path, fmt) as r:
            for ev in r.events():
                n += len(ev)
        return n

    n, s = best_of(run, repeat)
    return BenchRow(f"read {fmt} {path.name}", "evsort", n, s)


def _dv(path: Path) -> int:
    import dv_processing as dv

    rec = dv.io.MonoCameraRecording(str(path))
    n = 0
    while rec.isRunning():
        b = rec.getNextEventBatch()
        if b is not None:
            n += len(b)
    return n


def _expelliarmus(path: Path, fmt: str) -> int:
    from expelliarmus import Wizard

    return len(Wizard(encoding=fmt).read(str(path)))


def _faery(path: Path) -> int:
    import faery

    n = 0
    for packet in faery.events_stream_from_file(path):
        n += len(packet)
    return n


def time_peer(peer: str, path: Path, fmt: str, repeat: int) -> BenchRow | None:
    """One peer's best time reading ``path``; None when the peer is not installed or fails on it."""
    fns = {"dv-processing": lambda: _dv(path), "expelliarmus": lambda: _expelliarmus(path, fmt), "faery": lambda: _faery(path)}
    try:
        n, s = best_of(fns[peer], repeat)
    except ImportError:
        return None
    except Exception as e:  # a peer that cannot read the file is reported, not fatal
        print(f"evsort bench: {peer} failed on {path.name}: {type(e).__name__}: {e}", file=sys.stderr)
        return None
    return BenchRow(f"read {fmt} {path.name}", peer, n, s)


def _helper_rows(fmt: str, paths: list[Path]) -> list[BenchRow] | None:
    """Rows from the format modules' own benchmark helpers, when they provide one."""
    try:
        if fmt == "aedat4":
            for mod in ("evsort.inspection.io.aedat4", "evsort.inspection.io._bench_aedat4"):
                try:
                    fn = getattr(import_module(mod), "bench_aedat4", None)
                except ImportError:
                    continue
                if fn is not None:
                    return [r for p in paths for r in fn(p)]
            return None
        if fmt in ("evt2", "evt3", "dat"):
            try:
                fn = getattr(import_module("evsort.inspection.io._bench_prophesee"), "bench_prophesee", None)
            except ImportError:
                return None
            return list(fn(paths)) if fn is not None else None
    except EvsortError:
        raise
    except Exception as e:
        print(f"evsort bench: the {fmt} helper failed: {type(e).__name__}: {e}; timing the peers here instead", file=sys.stderr)
    return None


def bench_files(files: list[tuple[str, Path]], repeat: int) -> list[BenchRow]:
    """Time evsort and the peers on every (format, path)."""
    rows: list[BenchRow] = []
    by_fmt: dict[str, list[Path]] = {}
    for fmt, p in files:
        by_fmt.setdefault(fmt, []).append(p)
    for fmt, paths in by_fmt.items():
        helper = _helper_rows(fmt, paths)
        if helper:
            rows += helper
            covered = {r.task for r in helper if r.implementation == "evsort"}
        else:
            covered = set()
        for p in paths:
            if f"read {fmt} {p.name}" not in covered and not any(p.name in t for t in covered):
                rows.append(time_evsort(p, fmt, repeat))
            if not helper:
                for peer in PEER_FORMATS.get(fmt, ()):
                    r = time_peer(peer, p, fmt, repeat)
                    if r is not None:
                        rows.append(r)
    return rows


# inputs ---------------------------------------------------------------------------------
def synthetic_files(folder: Path, n_events: int, *, scale: int = 1) -> list[tuple[str, Path]]:
    """Write one synthetic recording per producible format; returns (format, path)."""
    from evsort.inspection.io import READERS, WRITERS
    from evsort.inspection.synthetic_recording import write_synthetic

    out = []
    for fmt, wcls in sorted(WRITERS.items()):
        if fmt not in READERS or not wcls.extensions:
            continue
        path = folder / f"synthetic_{n_events * scale}{wcls.extensions[0]}"
        try:
            write_synthetic(path, n_events * scale, fmt)
        except EvsortError as e:
            print(f"evsort bench: cannot synthesise {fmt}: {e}", file=sys.stderr)
            continue
        out.append((fmt, path))
    have = {f for f, _ in out}
    out += _encoded_prophesee(folder, n_events * scale, have)
    return out


def _encoded_prophesee(folder: Path, n: int, have: set[str]) -> list[tuple[str, Path]]:
    """EVT2/EVT3 files from the Prophesee module's benchmark encoder, when it offers one."""
    try:
        mod = import_module("evsort.inspection.io._bench_prophesee")
    except ImportError:
        return []
    out = []
    for fmt in ("evt2", "evt3"):
        fn = getattr(mod, f"write_{fmt}", None) or getattr(mod, f"encode_{fmt}", None)
        if fmt in have or fn is None:
            continue
        from evsort.inspection.synthetic_recording import synthetic_chunks

        path = folder / f"synthetic_{n}.{fmt}.raw"
        try:
            fn(path, synthetic_chunks(n, 640, 480), 640, 480)
        except TypeError:
            try:
                fn(path, n)
            except Exception as e:
                print(f"evsort bench: cannot encode {fmt}: {e}", file=sys.stderr)
                continue
        out.append((fmt, path))
    return out


def real_files() -> list[tuple[str, Path]]:
    """Real samples under ../shared/data/real that a registered reader opens."""
    from evsort.inspection.io import detect_format

    if not _REAL.is_dir():
        return []
    out = []
    for p in sorted(_REAL.rglob("*")):
        if not p.is_file() or p.name.endswith((".md", ".csv")) or p.name.endswith("_calib.txt"):
            continue
        try:
            out.append((detect_format(p), p))
        except EvsortError:
            continue
    return out


# memory ---------------------------------------------------------------------------------
_CHILD = r"""
import json, os, resource, sys, time, tracemalloc
import psutil
from evsort.inspection.io import open_recording
warm, path, fmt = sys.argv[1], sys.argv[2], sys.argv[3] or None
def stream(p):
    n = 0
    with open_recording(p, fmt) as r:
        for ev in r.events():
            n += len(ev)
    return n
proc = psutil.Process()
base = proc.memory_info().rss
stream(warm)  # compile and cache kernels outside the measurement
tracemalloc.start()
t0 = time.perf_counter()
n = stream(path)
secs = time.perf_counter() - t0
traced = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"events": n, "seconds": secs, "traced_peak": traced, "rss_growth": max(0, peak - base)}))
"""


def measure_memory(warm: Path, path: Path, fmt: str) -> dict:
    """Stream ``path`` in a fresh interpreter; return its peak memory figures."""
    res = subprocess.run([sys.executable, "-c", _CHILD, str(warm), str(path), fmt], capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit {res.returncode}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def memory_rows(folder: Path, n_events: int) -> list[BenchRow]:
    """Peak memory streaming a synthetic file and one 10× longer, per producible format."""
    small = dict(synthetic_files(folder / "mem1", n_events) if _mk(folder / "mem1") else [])
    rows = []
    big_dir = folder / "mem10"
    _mk(big_dir)
    from evsort.inspection.io import WRITERS
    from evsort.inspection.synthetic_recording import write_synthetic

    for fmt, p in small.items():
        t0 = time.perf_counter()
        if fmt in WRITERS:
            big = big_dir / p.name.replace(str(n_events), str(10 * n_events))
            write_synthetic(big, 10 * n_events, fmt)
        else:
            made = dict(_encoded_prophesee(big_dir, 10 * n_events, set()))
            if fmt not in made:
                continue
            big = made[fmt]
        write_s = time.perf_counter() - t0
        try:
            a = measure_memory(p, p, fmt)
            b = measure_memory(p, big, fmt)
        except Exception as e:
            print(f"evsort bench: memory of {fmt} not measured: {e}", file=sys.stderr)
            continue
        ratio_traced = b["traced_peak"] / a["traced_peak"] if a["traced_peak"] else float("nan")
        ratio_rss = b["rss_growth"] / a["rss_growth"] if a["rss_growth"] else float("nan")
        rows.append(
            BenchRow(
                f"memory {fmt} ×10",
                "evsort",
                b["events"],
                b["seconds"],
                extra={
                    "mem_x10": round(ratio_traced, 3),
                    "rss_x10": round(ratio_rss, 3),
                    "traced_mib": f"{a['traced_peak'] / 2**20:.1f}→{b['traced_peak'] / 2**20:.1f}",
                    "write_s": round(write_s, 2),
                },
            )
        )
        big.unlink(missing_ok=True)
    return rows


def _mk(p: Path) -> bool:
    p.mkdir(parents=True, exist_ok=True)
    return True


def bench_readers(
    as_json: bool = typer.Option(False, "--json", help="Print the rows as one JSON list."),
    files: list[Path] = typer.Option(None, "--files", help="Recordings to read instead of the default inputs (repeat the option)."),
    events: int = typer.Option(1_000_000, "--events", help="Events in each synthetic recording."),
    repeat: int = typer.Option(3, "--repeat", help="Timed runs per reader; the best counts."),
    memory: bool = typer.Option(True, "--memory/--no-memory", help="Also measure peak memory on a file and one 10× longer."),
    real: bool = typer.Option(True, "--real/--no-real", help="Also read the real samples under ../shared/data/real when present."),
):
    """ns/event of evsort's readers per format next to dv-processing, expelliarmus and faery; memory growth on a 10× longer file."""
    from evsort.inspection.io import detect_format

    if events <= 0 or repeat <= 0:
        raise ConfigError("--events and --repeat must be positive")
    rows: list[BenchRow] = []
    with tempfile.TemporaryDirectory(prefix="evsort-bench-") as tmp:
        folder = Path(tmp)
        if files:
            inputs = [(detect_format(p), p) for p in files]
        else:
            inputs = synthetic_files(folder, events)
            if real:
                inputs += real_files()
        rows += bench_files(inputs, repeat)
        if memory and not files:
            rows += memory_rows(folder, max(events // 4, 50_000))
    emit(rows, as_json, title="evsort bench readers")


def register(app: typer.Typer) -> None:
    from evsort.inspection.cli import main

    main.bench_app.command("readers")(bench_readers)
