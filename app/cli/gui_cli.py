"""``evsort gui [FILE]``, ``evsort view FILE --rerun`` and ``evsort bench gui``."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Optional

import typer


def _qt_app(headless: bool):
    try:
        from ..gui.application import qt_application
    except ImportError as e:  # the [gui] extra is missing
        from evsort.inspection.errors import ConfigError

        raise ConfigError(f"the GUI needs the [gui] extra (pip install 'evsort[gui]'): {e}") from None
    return qt_application(headless)


def _first_run_demo() -> Path | None:
    """The free-fall demo recording, opened when the program starts for the first time."""
    from evsort.inspection.errors import ConfigError

    try:
        from evsort.datasets import demo

        return demo.path("freefall")
    except (ImportError, ConfigError):
        return None


def screenshot(window, out: Path, at_ms: float | None, mode: str | None = None, *, from_screen: bool = False) -> Path:
    """Render ``window`` (with a recording open) at ``at_ms`` after the first event and save a PNG.

    ``from_screen`` grabs what the display shows instead of rendering the widgets (a real window).
    """
    from evsort.inspection.errors import ConfigError

    first = window.wait_frame(timeout_ms=60_000)
    if first is None:
        raise ConfigError(getattr(window, "last_error", None) or "the player showed nothing (see the status bar)")
    if mode is not None:
        i = window.mode_box.findData(mode)
        if i < 0:
            raise ConfigError(f"--view {mode!r}: known views are events, time_surface, recency, frame")
        window.mode_box.setCurrentIndex(i)
    window.wait_scan()
    t_first = window._t_first()
    if at_ms is not None:
        target = int(t_first + at_ms * 1000)
        window.seek(target)
        window.wait_frame(lambda vf: vf.t_us is not None and (vf.t_us >= target - 1000 or vf.ended))
    else:
        window.step()
        window.wait_frame()
    for _ in range(200):  # after a seek the look-ahead (objects still on screen, their decisions) fills in
        if window.playback is None or not window.playback.lookahead_missing():
            break
        window.wait_frame(timeout_ms=100)
    window.wait_frame(timeout_ms=300)  # let the last overlays settle
    return window.grab_png(out, from_screen=from_screen)


def register(app: typer.Typer) -> None:
    from . import main

    @app.command("gui")
    def gui(
        file: Optional[Path] = typer.Argument(None, help="Recording to open (any readable format)."),
        config: Optional[str] = typer.Option(
            None, "--config", "-c", help="Pipeline preset name or TOML file (default: the last one used)."
        ),
        shot: Optional[Path] = typer.Option(
            None, "--screenshot", help="Render the window to this PNG and exit (headless)."
        ),
        at_ms: Optional[float] = typer.Option(
            None, "--at-ms", help="With --screenshot: time to show, ms after the first event."
        ),
        view: Optional[str] = typer.Option(
            None, "--view", help="With --screenshot: events, time_surface, recency or frame."
        ),
        size: str = typer.Option("1400x900", "--size", help="With --screenshot: window size WxH."),
        from_screen: bool = typer.Option(
            False, "--from-screen",
            help="With --screenshot: grab the pixels the display shows (a real window, e.g. QT_QPA_PLATFORM=xcb "
                 "under Xvfb) instead of rendering the widgets offscreen.",
        ),
        settings: Optional[Path] = typer.Option(
            None, "--settings", help="Keep settings in this ini file instead of the user's."
        ),
        model: Optional[Path] = typer.Option(
            None, "--model", "-m", help="Classifier model (.safetensors): classify and sort with it."
        ),
        source: Optional[str] = typer.Option(
            None, "--source", help="Show and sort a live DV network stream, tcp://HOST:PORT, instead of a FILE."
        ),
        stall_s: float = typer.Option(
            10.0, "--stall-s", min=0.1, help="With --source: end the stream after this long without events (s)."
        ),
    ):
        """The desktop program: play a recording through a pipeline, inspect and label objects."""
        from evsort.inspection.errors import ConfigError

        if source is not None:
            from evsort.inspection.io.network import parse_tcp_url

            parse_tcp_url(source)  # a malformed URL is a user mistake: one line, before any window opens
            if file is not None:
                raise ConfigError("give a FILE or --source URL, not both")
            if shot is not None:
                raise ConfigError("--screenshot shows a FILE; a live --source has no time to show")
        if shot is not None and file is None:
            raise ConfigError("--screenshot needs a FILE to show")
        qapp = _qt_app(headless=shot is not None)
        from ..gui.main_window import MainWindow, settings_for

        if shot is not None and settings is None:
            # the user's current pipeline, but a headless run leaves the user's settings (layout, recent files) alone
            config = config or settings_for().value("last_preset", None)
            settings = Path(tempfile.mkdtemp(prefix="evsort-gui-")) / "settings.ini"
        if model is not None and not model.is_file():
            raise ConfigError(f"--model {model}: no such file")
        win = MainWindow(settings_for(str(settings) if settings else None), config=config,
                         model=str(model) if model else None)
        if shot is not None:
            try:
                w, h = (int(v) for v in size.lower().split("x"))
            except ValueError:
                raise ConfigError(f"--size {size!r}: expected WxH, e.g. 1400x900") from None
            win.resize(w, h)
        win.show()
        if source is not None:
            win.open_source(source, stall_s=stall_s)
        elif file is None and shot is None and not win.recent_files():
            file = _first_run_demo()
        if file is not None and not win.open_file(file):
            if shot is not None:
                win.close()
                raise ConfigError(win.last_error)
        if shot is not None:
            try:
                out = screenshot(win, shot, at_ms, view, from_screen=from_screen)
            finally:
                win.close()
            print(f"wrote {out}")
            return
        qapp.exec()

    @app.command("view")
    def view(
        file: Path = typer.Argument(..., help="Recording to log."),
        config: str = typer.Option("freefall", "--config", "-c", help="Pipeline preset name or TOML file."),
        rerun: bool = typer.Option(False, "--rerun", help="Log to rerun (spawn a viewer, or --save to a file)."),
        save: Optional[Path] = typer.Option(None, "--save", help="Write the rerun recording to this .rrd file."),
        max_points: int = typer.Option(
            500_000, "--max-points-per-s", help="Events per second of stream time logged at most."
        ),
        set_: list[str] = typer.Option([], "--set", help="Override a parameter: STAGE.FIELD=VALUE (repeatable)."),
    ):
        """Run a pipeline over a recording and show it in rerun: events, frames, ROI boxes, tracks, rates."""
        from evsort.inspection.errors import ConfigError
        from evsort.inspection.io import open_recording
        from evsort.inspection.pipeline import Pipeline
        from evsort.inspection.rerun_log import RerunLogger, can_spawn_viewer, log_run
        from evsort.inspection.runner import Runner

        if not rerun:
            raise ConfigError("evsort view logs to rerun: give --rerun (and --save FILE.rrd where no viewer can open)")
        spawn = save is None
        if spawn and not can_spawn_viewer():
            raise ConfigError("no rerun viewer can open here (no display or no `rerun` program); give --save out.rrd")
        pipe = Pipeline.load(config)
        pipe.apply_overrides(set_)
        reader = open_recording(file)
        logger = RerunLogger(Path(file).name, reader.info.width, reader.info.height, save=save, spawn=spawn,
                             max_points_per_s=max_points)
        runner = Runner(pipe)
        log_run(runner, reader, logger)
        st = runner.stats
        print(f"logged {st.packets} packets, {logger.logged_points} event points, {logger.logged_objects} objects"
              + (f" to {save}" if save else " to the viewer"))

    @main.bench_app.command("gui")
    def bench_gui(
        rate: float = typer.Option(2e6, "--rate", help="Event rate of the synthetic recording (events/s)."),
        seconds: float = typer.Option(3.0, "--seconds", help="Wall time to play."),
        speed: float = typer.Option(1.0, "--speed", help="Playback speed."),
        config: str = typer.Option("freefall", "--config", "-c", help="Pipeline preset name or TOML file."),
        size: str = typer.Option("640x480", "--sensor", help="Sensor size WxH of the synthetic recording."),
        json_out: bool = typer.Option(False, "--json", help="Print JSON rows."),
        seek_hours: float = typer.Option(
            1.0, "--seek-hours", min=0.0, help="Length of the recording the seek row jumps around in (0: no seek row)."
        ),
        seek_rate: float = typer.Option(
            10_000.0, "--seek-rate", min=1.0, help="Event rate of that long recording (events/s)."
        ),
        seek_formats: list[str] = typer.Option(
            ["aedat4"], "--seek-format",
            help=f"Format of the long recording, one seek row each (repeatable): {', '.join(SEEK_FORMATS)}.",
        ),
        thread_nice: Optional[str] = typer.Option(
            None, "--thread-nice", metavar="PLAYER:SCAN",
            help="Niceness the player and the timeline scan add to their threads (default: the window's own, "
                 "see worker.PLAYER_NICE/SCAN_NICE; 0:0 = none).",
        ),
        switch_ms: Optional[float] = typer.Option(
            None, "--switch-ms", min=0.01,
            help="The interpreter's thread switch interval while playing (ms; Python's default is 5).",
        ),
    ):
        """Event-loop stalls of the window while it plays a recording at RATE events/s (max and 95th percentile, ms)."""
        from evsort.inspection.errors import ConfigError
        from evsort.inspection.synthetic_recording import write_synthetic

        from ..bench.rows import BenchRow, emit
        from ..gui import worker
        from ..gui.main_window import MainWindow, settings_for
        from ..gui.stall_bench import measure_stalls

        if thread_nice is not None:
            try:
                worker.PLAYER_NICE, worker.SCAN_NICE = (int(v) for v in thread_nice.split(":"))
            except ValueError:
                raise ConfigError(f"--thread-nice {thread_nice!r}: expected PLAYER:SCAN, e.g. 3:10") from None
        w, h = (int(v) for v in size.lower().split("x"))
        tmp = Path(tempfile.mkdtemp(prefix="evsort-bench-gui-"))
        n = int(rate * seconds * max(speed, 1.0) * 1.2)
        path = write_synthetic(tmp / "bench.h5", n, width=w, height=h, rate_hz=rate)
        _qt_app(headless=True)
        win = MainWindow(settings_for(str(tmp / "settings.ini")), config=config)
        win.resize(1400, 900)
        win.show()
        before = sys.getswitchinterval()
        if switch_ms is not None:
            sys.setswitchinterval(switch_ms / 1e3)
        try:
            r = measure_stalls(win, path, seconds=seconds, speed=speed)
        finally:
            sys.setswitchinterval(before)
            win.close()
            path.unlink(missing_ok=True)
        r["switch_ms"] = sys.getswitchinterval() * 1e3 if switch_ms is None else switch_ms
        r["thread_nice"] = f"{worker.PLAYER_NICE}:{worker.SCAN_NICE}"
        row = BenchRow(
            f"gui playback {rate / 1e6:g} Mev/s x{speed:g} ({config})",
            "evsort gui",
            r["events_processed"],
            r["wall_s"],
            extra={
                k: round(v, 3) if isinstance(v, float) else v
                for k, v in r.items()
                if k not in ("wall_s", "events_processed")
            },
        )
        rows = [row]
        unknown = sorted(set(seek_formats) - set(SEEK_FORMATS))
        if unknown:
            raise ConfigError(f"--seek-format {unknown[0]!r} is not one of {', '.join(SEEK_FORMATS)}")
        for fmt in dict.fromkeys(seek_formats) if seek_hours > 0 else ():
            rows.append(_seek_row(tmp, seek_hours, seek_rate, config, fmt))
        if not json_out:  # one line per seek does not fit a table cell: --json lists them
            for r in rows:
                r.extra.pop("seek_log", None)
        emit(rows, json_out, title="GUI responsiveness")


#: formats of the seek row's long recording: file suffix and sensor size (ATIS .bin holds y < 240)
SEEK_FORMATS = {"aedat4": (".aedat4", 346, 260), "atis-bin": (".bin", 240, 180), "event-stream": (".es", 346, 260)}


def _long_recording(tmp: Path, hours: float, rate: float, fmt: str = "aedat4") -> Path:
    """A recording of ``hours`` of uniform noise at ``rate`` in ``fmt`` (written in 1M-event chunks).

    AEDAT4 with the product's writer; ATIS .bin and Event Stream (no writers) with the readers' encoders.
    """
    from evsort.inspection.io.aedat4.writer import Aedat4Writer
    from evsort.inspection.io.atis_bin import BinEncoder
    from evsort.inspection.io.event_stream import EventStreamEncoder
    from evsort.inspection.synthetic_recording import synthetic_chunks

    suffix, w, h = SEEK_FORMATS[fmt]
    path = tmp / f"long{suffix}"
    chunks = synthetic_chunks(int(hours * 3600 * rate), w, h, rate_hz=rate, chunk_events=1 << 20)
    if fmt == "aedat4":
        with Aedat4Writer(path, w, h) as writer:
            for ev in chunks:
                writer.write(ev)
        return path
    encoder = BinEncoder() if fmt == "atis-bin" else EventStreamEncoder(w, h)
    with open(path, "wb") as f:
        if isinstance(encoder, EventStreamEncoder):
            f.write(encoder.header())
        for ev in chunks:
            f.write(encoder.encode(ev))
    return path


def _seek_row(tmp: Path, hours: float, rate: float, config: str, fmt: str = "aedat4"):
    """Seeks anywhere in a long recording: the time from the request to the frame that shows the target."""
    import time

    from ..bench.rows import BenchRow
    from ..gui.main_window import MainWindow, settings_for
    from ..gui.stall_bench import measure_seeks

    t0 = time.perf_counter()
    path = _long_recording(tmp, hours, rate, fmt)
    write_s = time.perf_counter() - t0
    win = MainWindow(settings_for(str(tmp / "settings-seek.ini")), config=config)
    win.resize(1400, 900)
    win.show()
    try:
        r = measure_seeks(win, path)
    finally:
        win.close()
        path.unlink(missing_ok=True)
    r["write_s"] = write_s
    return BenchRow(
        f"gui seek in {hours:g} h at {rate / 1e3:g} kev/s ({fmt}, {config})",
        "evsort gui",
        0,  # not a throughput row: the figures are the seek times
        r["seek_max_ms"] / 1e3,
        extra={k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()},
    )
