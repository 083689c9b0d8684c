"""``evsort bench readers``: reading speed per format next to peer libraries, and memory growth.

Inputs: a synthetic recording per format evsort can produce (its writers, and
the EVT 2.0/3.0 encoder), written into a temporary folder, plus the real samples
under ``../shared/data/real`` when present — or the files given with ``--files``.
Every file is read to the end by evsort's reader and, in the same run, by the
peers that read that format: dv-processing (AEDAT4), expelliarmus and faery
(EVT 2.0, EVT 3.0, DAT). The AEDAT4 and Prophesee modules provide their own
timing helpers (``bench_aedat4``, ``bench_prophesee``); they are used when present.

Memory: per producible format, a synthetic file and one 10× longer are streamed,
each in a fresh interpreter; the ``memory`` rows give the peak traced allocation
(numpy and Python) of both and their ratio ``mem_x10`` (goal ≤ 1.1), and the
same for the growth of the resident set (``rss_x10``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from importlib import import_module
from pathlib import Path

import typer

from evsort.inspection.errors import ConfigError, EvsortError

from .rows import BenchRow, best_of, emit

#: Peers timed here for formats whose module offers no benchmark helper.
PEER_FORMATS = {
    "aedat4": ("dv-processing",),
    "evt2": ("expelliarmus", "faery"),
    "evt3": ("expelliarmus", "faery"),
    "dat": ("expelliarmus", "faery"),
}

_REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


def _warn(msg: str) -> None:
    print(f"evsort bench: {msg}", file=sys.stderr, flush=True)


# evsort and the peers, timed here ---------------------------------------------------------
def _read_evsort(path: Path) -> int:
    from evsort.inspection.io import open_recording

    n = 0
    with open_recording(path) as r:
        for ev in r.events():
            n += len(ev)
    return n


def _read_dv(path: Path) -> int:
    import dv_processing as dv

    rec = dv.io.MonoCameraRecording(str(path))
    n = 0
    while rec.isRunning():
        b = rec.getNextEventBatch()
        if b is not None:
            n += len(b)
    return n


def _read_expelliarmus(path: Path, fmt: str) -> int:
    from expelliarmus import Wizard

    return len(Wizard(encoding=fmt).read(str(path)))


def _read_faery(path: Path) -> int:
    import faery

    n = 0
    for packet in faery.events_stream_from_file(path):
        n += len(packet)
    return n


def time_readers(impls: tuple[str, ...], path: Path, fmt: str, label: str, repeat: int) -> list[BenchRow]:
    """Best read of ``path`` by each of ``impls`` (evsort and peers), in alternating rounds.

    Each implementation reads once to warm up (numba kernels, page cache); a peer
    that is absent or cannot read the file is left out (and said so). Rounds run
    every implementation once, so each starts with caches the others used and a
    change of the machine's load hits all; short files get more rounds (up to 50,
    about a quarter second each), as in the AEDAT4 and Prophesee benchmarks.
    """
    fns = {
        "evsort": lambda: _read_evsort(path),
        "dv-processing": lambda: _read_dv(path),
        "expelliarmus": lambda: _read_expelliarmus(path, fmt),
        "faery": lambda: _read_faery(path),
    }
    best: dict[str, tuple[int, float]] = {}
    for impl in impls:
        fn = fns[impl]
        try:
            best[impl] = best_of(fn, 1)  # the warm-up read
        except ImportError:
            continue
        except EvsortError:
            raise
        except Exception as e:  # a peer that cannot read this file is reported, not fatal
            _warn(f"{impl} cannot read {path.name}: {type(e).__name__}: {e}")
    slowest = max((sec for _, sec in best.values()), default=0.0)
    rounds = max(repeat, min(50, int(0.25 / max(slowest, 1e-4))))
    for _ in range(rounds):
        for impl in best:
            n, sec = best_of(fns[impl], 1)
            if sec < best[impl][1]:
                best[impl] = (n, sec)
    return [BenchRow(f"read {fmt}", impl, n, sec, extra={"file": label}) for impl, (n, sec) in best.items()]


def _helper(fmt: str):
    """The format module's own benchmark function, or None."""
    where = {
        "aedat4": (("evsort.app.bench.aedat4", "bench_aedat4"),),
        "evt2": (("evsort.app.bench.prophesee", "bench_prophesee"),),
        "evt3": (("evsort.app.bench.prophesee", "bench_prophesee"),),
    }.get(fmt, ())
    for mod, name in where:
        try:
            fn = getattr(import_module(mod), name, None)
        except ImportError:
            continue
        if fn is not None:
            return fn
    return None


def bench_files(files: list[tuple[str, Path, str]], repeat: int, prophesee_synthetic: int = 0) -> list[BenchRow]:
    """Time evsort and the peers on every (format, path, label)."""
    rows: list[BenchRow] = []
    by_fmt: dict[str, list[tuple[Path, str]]] = {}
    for fmt, p, label in files:
        by_fmt.setdefault(fmt, []).append((p, label))
    # the Prophesee helper times evt2 and evt3 files together and adds its own long synthetic files
    prophesee = _helper("evt2")
    if prophesee is not None and (prophesee_synthetic or any(f in by_fmt for f in ("evt2", "evt3"))):
        paths = [p for f in ("evt2", "evt3") for p, _ in by_fmt.pop(f, [])]
        try:
            rows += prophesee(paths, synthetic_events_n=prophesee_synthetic, repeat=repeat)
        except EvsortError:
            raise
        except Exception as e:
            _warn(f"bench_prophesee failed ({type(e).__name__}: {e})")
    for fmt, items in by_fmt.items():
        helper = _helper(fmt) if fmt == "aedat4" else None
        for p, label in items:
            if helper is not None:
                try:
                    got = helper(p, repeat=repeat)
                    for r in got:
                        r.extra["file"] = label
                    rows += got
                    continue
                except EvsortError:
                    raise
                except Exception as e:
                    _warn(f"bench_aedat4 failed on {p.name} ({type(e).__name__}: {e}); timing here")
            rows += time_readers(("evsort", *PEER_FORMATS.get(fmt, ())), p, fmt, label, repeat)
    return rows


# inputs ---------------------------------------------------------------------------------
def synthetic_inputs(folder: Path, n_events: int, skip: set[str] = frozenset()) -> list[tuple[str, Path, str]]:
    """A synthetic recording per producible format (not those in ``skip``): (reader format, path, label)."""
    from evsort.inspection.io import detect_format
    from evsort.inspection.synthetic_recording import (
        producible_formats,
        write_synthetic_any,
    )

    out = []
    for fmt, ext in sorted(producible_formats().items()):
        if fmt in skip:
            continue
        path = folder / f"synthetic_{fmt}{ext}"
        try:
            write_synthetic_any(path, n_events, fmt)
        except EvsortError as e:
            _warn(f"cannot synthesise {fmt}: {e}")
            continue
        out.append((detect_format(path), path, f"synthetic {n_events / 1e6:g}M ({fmt})"))
        if fmt == "aedat4":
            out.append(("aedat4", _dv_sized_aedat4(folder / "synthetic_aedat4_dv_packets.aedat4", n_events),
                        f"synthetic {n_events / 1e6:g}M (aedat4, {DV_PACKET_EVENTS} events per packet)"))
    return out


#: events per packet in the DV-like AEDAT4 input: DV's recorder writes a packet every
#: few milliseconds (the real DVXplorer sample: ~1900 events per packet), where
#: evsort's writer packs 32768
DV_PACKET_EVENTS = 2000


def _dv_sized_aedat4(path: Path, n_events: int) -> Path:
    from evsort.inspection.io.aedat4 import Aedat4Writer
    from evsort.inspection.synthetic_recording import synthetic_chunks

    width, height = 640, 480
    with Aedat4Writer(path, width, height, packet_events=DV_PACKET_EVENTS) as w:
        for ev in synthetic_chunks(n_events, width, height, seed=0):
            w.write(ev)
    return path


def real_inputs() -> list[tuple[str, Path, str]]:
    """Real samples under ../shared/data/real that a registered reader opens."""
    from evsort.inspection.io import detect_format

    if not _REAL.is_dir():
        return []
    out = []
    for p in sorted(_REAL.rglob("*")):
        if not p.is_file() or p.name.endswith((".md", "_labels.csv", "_calib.txt")):
            continue
        try:
            out.append((detect_format(p), p, p.name))
        except EvsortError:
            continue
    return out


# memory ---------------------------------------------------------------------------------
_CHILD = r"""
import json, resource, sys, time, tracemalloc
from evsort.inspection.io import open_recording

def status_kib(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    raise OSError(key)

def stream(p):
    n = 0
    with open_recording(p) as r:
        for ev in r.events():
            n += len(ev)
    return n

warm, path = sys.argv[1], sys.argv[2]
try:
    base = status_kib("VmRSS:")
except OSError:
    import psutil
    base = psutil.Process().memory_info().rss
stream(warm)  # compile and load kernels outside the measurement
tracemalloc.start()
t0 = time.perf_counter()
n = stream(path)
secs = time.perf_counter() - t0
traced = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()

def peak_rss():
    # VmHWM is this process image's high-water mark; ru_maxrss would carry the parent's over exec
    try:
        return status_kib("VmHWM:")
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * (1 if sys.platform == "darwin" else 1024)

peak = peak_rss()
print(json.dumps({"events": n, "seconds": secs, "traced_peak": traced, "rss_growth": max(0, peak - base)}))
"""


def stream_memory(path: Path, warm: Path | None = None) -> dict:
    """Stream ``path`` in a fresh interpreter (after reading ``warm`` once); return its peak memory.

    Returns a dict with ``events``, ``seconds``, ``traced_peak`` (bytes, the most
    numpy/Python memory traced at once while streaming) and ``rss_growth`` (bytes
    the process's peak resident set grew above its size after the imports).
    """
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, str(warm or path), str(path)], capture_output=True, text=True, timeout=900
    )
    if res.returncode != 0:
        tail = res.stderr.strip().splitlines()
        raise RuntimeError(tail[-1] if tail else f"exit code {res.returncode}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def memory_rows(folder: Path, n_events: int) -> list[BenchRow]:
    """Peak memory streaming a synthetic file and one 10× longer, per producible format."""
    from evsort.inspection.io import detect_format
    from evsort.inspection.synthetic_recording import (
        producible_formats,
        write_synthetic_any,
    )

    rows = []
    for fmt, ext in sorted(producible_formats().items()):
        small, big = folder / f"mem_{fmt}_1x{ext}", folder / f"mem_{fmt}_10x{ext}"
        try:
            write_synthetic_any(small, n_events, fmt)
            write_synthetic_any(big, 10 * n_events, fmt)
            a = stream_memory(small)
            b = stream_memory(big, warm=small)
        except (EvsortError, RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            _warn(f"memory of {fmt} not measured: {e}")
            continue
        ratio = b["traced_peak"] / a["traced_peak"] if a["traced_peak"] else float("nan")
        rss_ratio = b["rss_growth"] / a["rss_growth"] if a["rss_growth"] else float("nan")
        rows.append(
            BenchRow(
                f"memory {detect_format(small)} ×10",
                "evsort",
                b["events"],
                b["seconds"],
                extra={
                    "file": f"synthetic {n_events / 1e6:g}M→{10 * n_events / 1e6:g}M ({fmt})",
                    "mem_x10": round(ratio, 3),
                    "peak_MiB": round(b["traced_peak"] / 2**20, 1),
                    "rss_x10": round(rss_ratio, 3),
                },
            )
        )
        small.unlink(missing_ok=True)
        big.unlink(missing_ok=True)
    return rows


def bench_readers(
    as_json: bool = typer.Option(False, "--json", help="Print the rows as one JSON list."),
    files: list[Path] = typer.Option(
        None, "--files", help="Recordings to read instead of the default inputs (repeat the option)."
    ),
    events: int = typer.Option(2_000_000, "--events", help="Events in each synthetic speed-test recording."),
    memory_events: int = typer.Option(
        2_500_000, "--memory-events", help="Events in the shorter memory-test recording (the other has 10×)."
    ),
    repeat: int = typer.Option(
        3,
        "--repeat",
        help="Timed rounds, each reader once per round (short files get more, up to 50); the best read counts.",
    ),
    memory: bool = typer.Option(True, "--memory/--no-memory", help="Measure peak memory on a file and one 10× longer."),
    real: bool = typer.Option(
        True, "--real/--no-real", help="Also read the real samples under ../shared/data/real when present."
    ),
):
    """ns/event of evsort's readers per format next to dv-processing, expelliarmus and faery; memory on a 10× longer
    file."""
    from evsort.inspection.io import detect_format

    if events <= 0 or repeat <= 0 or memory_events <= 0:
        raise ConfigError("--events, --memory-events and --repeat must be positive")
    rows: list[BenchRow] = []
    with tempfile.TemporaryDirectory(prefix="evsort-bench-") as tmp:
        folder = Path(tmp)
        if files:
            inputs = [(detect_format(p), p, p.name) for p in files]
            rows += bench_files(inputs, repeat)
        else:
            # the Prophesee helper writes its own long EVT 2.0/3.0 files
            skip = {"evt2", "evt3"} if _helper("evt2") is not None else set()
            inputs = synthetic_inputs(folder, events, skip) + (real_inputs() if real else [])
            rows += bench_files(inputs, repeat, prophesee_synthetic=events if skip else 0)
            for _, p, _ in inputs:
                if p.parent == folder:
                    p.unlink(missing_ok=True)
            if memory:
                rows += memory_rows(folder, memory_events)
    emit(rows, as_json, title="evsort bench readers")


def register(app: typer.Typer) -> None:
    from ..cli import main

    main.bench_app.command("readers")(bench_readers)
