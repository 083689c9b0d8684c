"""The main window: player, timeline, docks (pipeline, objects, statistics), menus, settings.

Docks and menus are registered through :meth:`MainWindow.add_dock` and
:attr:`MainWindow.menus`, so later tools (classifier, training, batch runs) add
theirs the same way without touching the player.
"""

from __future__ import annotations

import gc
import json
import time
from collections import deque
from pathlib import Path

from PySide6.QtCore import QSettings, Qt, QThread
from PySide6.QtGui import QAction, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QComboBox,
    QDockWidget,
    QDoubleSpinBox,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QMainWindow,
    QMessageBox,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from evsort.inspection.errors import EvsortError
from evsort.inspection.io import open_recording
from evsort.inspection.pipeline import Pipeline
from evsort.inspection.playback import Playback
from evsort.inspection.preset_choice import choose_preset, sensor_key

from .calibration_wizard import CalibrationWizard
from .objects_panel import ObjectsPanel
from .pipeline_panel import PipelinePanel
from .rerun_actions import RerunActions
from .stats_panel import StatsPanel
from .views import OVERLAYS, EventView, Timeline
from .worker import MAX_SPEED, MIN_SPEED, PlayerThread, ScanThread, ViewFrame, open_for_ui

__all__ = ["MainWindow", "settings_for"]

MAX_RECENT = 10
#: files whose preset the window remembers (the oldest are forgotten)
MAX_REMEMBERED = 500
VIEW_LABELS = {"events": "Event frame", "time_surface": "Time surface", "recency": "Recency", "frame": "DAVIS frame"}
SEEK_STEP_US = 100_000


def freeze_heap_once() -> None:
    """Move every object alive now out of the reach of Python's full collections, the first time only.

    After the first recording is open the program holds ~200 k objects that live as long as
    it does (modules, functions and classes of numpy, scipy, numba, Qt, pyqtgraph, the stages).
    A full collection walks all of them — 150-300 ms of CPU on a 2-core AMD EPYC at load ~5,
    holding the interpreter lock, measured inside a single seek of `evsort bench gui`
    (574 ms where the others took 39-58) — so it stalled whatever it landed in.
    Frozen, they are skipped; objects freed by their reference count still go at once, only
    cycles among these first objects would stay (they are the program's own, alive to the end).
    """
    global _HEAP_FROZEN
    if not _HEAP_FROZEN:
        _HEAP_FROZEN = True
        gc.freeze()


_HEAP_FROZEN = False


def settings_for(path: str | None = None) -> QSettings:
    """The GUI's settings: the user's (default) or an ini file (tests, portable use)."""
    if path:
        return QSettings(str(path), QSettings.IniFormat)
    return QSettings("evsort", "evsort-gui")


class MainWindow(QMainWindow):
    """The evsort desktop program.

    Parameters
    ----------
    settings : QSettings, optional
        Where layout, recent files and the last preset persist.
    config : str, optional
        Pipeline preset name or TOML path (default: the last one used, else ``freefall``).
    """

    def __init__(self, settings: QSettings | None = None, config: str | None = None, model: str | None = None):
        super().__init__()
        self.settings = settings or settings_for()
        self.setWindowTitle("evsort")
        self.setAcceptDrops(True)
        self.resize(1400, 900)
        self.player: PlayerThread | None = None
        self.playing = False
        #: UI-thread time spent on each arriving frame (the part of a stall this window causes itself).
        self.frame_handling_ms: deque[float] = deque(maxlen=5000)
        self.scanner: ScanThread | None = None
        self.playback: Playback | None = None
        self.path: str | None = None
        self.last_frame: ViewFrame | None = None
        self.scan: dict | None = None
        self.wizard: CalibrationWizard | None = None
        self.menus: dict[str, object] = {}
        self.docks: dict[str, QDockWidget] = {}
        self._preview_mask = None
        self._shown_error: str | None = None
        self.last_error: str | None = None
        self._opening = False
        self.preset_reason = "given" if config else "the last one used"

        # an explicit config (``evsort gui FILE --config X``) is for the first file; later files get their match
        self._forced_config = config
        config = config or self.settings.value("last_preset", "freefall")
        #: the classifier's model file every preset gets (``--model``), or None
        self.model_path: str | None = str(model) if model else None
        try:
            pipeline = self._pipeline_for(config)
            self.config = str(config)
        except EvsortError as e:
            self.statusBar().showMessage(f"pipeline {config}: {e}; using freefall")
            pipeline, self.config = Pipeline.load("freefall"), "freefall"

        self._build_central()
        self.pipeline_panel = PipelinePanel(pipeline, self._apply_edit)
        self.pipeline_panel.pipeline_replaced.connect(self._pipeline_replaced)
        self.objects_panel = ObjectsPanel()
        self._class_keys_from_model(pipeline)
        self.objects_panel.jump_requested.connect(self.seek)
        self.objects_panel.labels_changed.connect(
            lambda: self.last_frame is not None and self._draw_overlays(self.last_frame)
        )
        self.stats_panel = StatsPanel()
        self.add_dock("pipeline", "Pipeline", self.pipeline_panel, Qt.RightDockWidgetArea)
        self.add_dock("objects", "Objects", self.objects_panel, Qt.RightDockWidgetArea)
        self.add_dock("statistics", "Statistics", self.stats_panel, Qt.RightDockWidgetArea)
        self.tabifyDockWidget(self.docks["objects"], self.docks["statistics"])
        self.docks["statistics"].visibilityChanged.connect(lambda shown: shown and self.stats_panel.redraw_if_stale())
        self.docks["objects"].raise_()
        self.rerun = RerunActions(self)
        self._build_menus()
        self._build_shortcuts()
        self._restore_player_settings()
        geo = self.settings.value("geometry")
        if geo is not None:
            self.restoreGeometry(geo)
        state = self.settings.value("window_state")
        if state is not None:
            self.restoreState(state)

    # layout ---------------------------------------------------------------------------------
    def _build_central(self) -> None:
        central = QWidget()
        lay = QVBoxLayout(central)
        self.view = EventView()
        lay.addWidget(self.view, 1)
        bar = QHBoxLayout()
        self.play_button = QPushButton("▶ Play")
        self.play_button.setObjectName("play_button")
        self.play_button.setToolTip("Play / pause (Space)")
        self.play_button.clicked.connect(self.toggle_play)
        step = QPushButton("Step ▸")
        step.setToolTip("One packet forward (→); ← goes one packet back")
        step.clicked.connect(self.step)
        self.speed = QDoubleSpinBox()
        self.speed.setObjectName("speed")
        self.speed.setDecimals(2)
        self.speed.setRange(MIN_SPEED, MAX_SPEED)
        self.speed.setValue(1.0)
        self.speed.setSingleStep(0.1)
        self.speed.setSuffix(" ×")
        self.speed.setToolTip("Playback speed relative to real time (0.01× – 10×)")
        self.speed.valueChanged.connect(lambda v: self.player and self.player.set_speed(v))
        self.accumulation = QSpinBox()
        self.accumulation.setObjectName("accumulation")
        self.accumulation.setRange(1, 10_000)
        self.accumulation.setValue(10)
        self.accumulation.setSuffix(" ms")
        self.accumulation.setToolTip("Accumulation time of the event frame (and decay of time surface and recency)")
        self.accumulation.editingFinished.connect(self._accumulation_changed)
        self.mode_box = QComboBox()
        self.mode_box.setObjectName("mode_box")
        for k, v in VIEW_LABELS.items():
            self.mode_box.addItem(v, k)
        self.mode_box.currentIndexChanged.connect(lambda i: self.set_mode(self.mode_box.itemData(i)))
        self.time_label = QLabel("no recording")
        self.time_label.setObjectName("time_label")
        self.count_label = QLabel("")
        self.count_label.setObjectName("count_label")
        for w in (self.play_button, step, QLabel("speed"), self.speed, QLabel("accumulate"), self.accumulation,
                  self.mode_box, self.time_label):
            bar.addWidget(w)
        bar.addStretch(1)
        lay.addLayout(bar)
        lay.addWidget(self.count_label)
        self.timeline = Timeline()
        self.timeline.setFixedHeight(130)
        self.timeline.seek_requested.connect(self.seek)
        lay.addWidget(self.timeline)
        self.setCentralWidget(central)

    def add_dock(self, key: str, title: str, widget: QWidget, area=Qt.RightDockWidgetArea) -> QDockWidget:
        """Add a dock (saved with the layout under ``key``) and its switch in the View menu."""
        dock = QDockWidget(title, self)
        dock.setObjectName(f"dock_{key}")
        dock.setWidget(widget)
        self.addDockWidget(area, dock)
        self.docks[key] = dock
        view_menu = self.menus.get("view")
        if view_menu is not None:
            view_menu.addAction(dock.toggleViewAction())
        return dock

    def _build_menus(self) -> None:
        bar = self.menuBar()
        file_menu = bar.addMenu("&File")
        self.menus["file"] = file_menu
        act = QAction("&Open recording…", self, shortcut=QKeySequence.Open)
        act.triggered.connect(self._open_dialog)
        file_menu.addAction(act)
        self.recent_menu = file_menu.addMenu("Open &recent")
        self._fill_recent()
        file_menu.addSeparator()
        act = QAction("Save &screenshot…", self)
        act.triggered.connect(self._screenshot_dialog)
        file_menu.addAction(act)
        act = QAction("&Quit", self, shortcut=QKeySequence.Quit)
        act.triggered.connect(self.close)
        file_menu.addAction(act)

        view_menu = bar.addMenu("&View")
        self.menus["view"] = view_menu
        self._overlay_actions: dict[str, QAction] = {}
        for key, label in OVERLAYS.items():
            a = QAction(label, self, checkable=True, checked=True)
            a.toggled.connect(lambda on, k=key: self._overlay(k, on))
            view_menu.addAction(a)
            self._overlay_actions[key] = a
        view_menu.addSeparator()
        for dock in self.docks.values():
            view_menu.addAction(dock.toggleViewAction())

        tools = bar.addMenu("&Tools")
        self.menus["tools"] = tools
        act = QAction("Load classifier &model…", self)
        act.triggered.connect(self._model_dialog)
        tools.addAction(act)
        act = QAction("&Train / evaluate…", self)
        act.triggered.connect(self.open_training)
        tools.addAction(act)
        act = QAction("&Batch classification…", self)
        act.triggered.connect(self.open_batch)
        tools.addAction(act)
        act = QAction("&Hot-pixel calibration…", self)
        act.triggered.connect(self.open_calibration)
        tools.addAction(act)
        tools.addSeparator()
        act = QAction("Show in &rerun", self)
        act.triggered.connect(self.rerun.show_in_rerun)
        tools.addAction(act)
        act = QAction("Serve rerun &web viewer (127.0.0.1)", self)
        act.triggered.connect(self.rerun.serve_web)
        tools.addAction(act)

    def _build_shortcuts(self) -> None:
        def sc(key, fn):
            s = QShortcut(QKeySequence(key), self)
            s.activated.connect(fn)
            return s

        sc(Qt.Key_Space, self.toggle_play)
        sc(Qt.Key_Right, self.step)
        sc(Qt.Key_Left, self.step_back)
        sc("Shift+Right", lambda: self.seek_relative(SEEK_STEP_US))
        sc("Shift+Left", lambda: self.seek_relative(-SEEK_STEP_US))
        sc(Qt.Key_Home, lambda: self.seek(self._t_first()))
        for k in range(10):
            sc(str(k), lambda k=k: self.objects_panel.label_selected(k))

    # recordings ------------------------------------------------------------------------------------
    def _open_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open recording", str(Path(self.path).parent) if self.path else "")
        if path:
            self.open_file(path)

    def open_file(self, path: str | Path) -> bool:
        """Open a recording; a file no reader accepts gives a dialog with the reader's message."""
        path = str(path)
        try:
            reader = open_recording(path)
            info = reader.info
            reader.close()
            forced, self._forced_config = self._forced_config, None
            if forced is None:
                self._use_matching_preset(path, info)
            playback = Playback(lambda: open_for_ui(path), self.pipeline_panel.pipeline,
                                accumulation_us=self.accumulation.value() * 1000)
        except EvsortError as e:
            self.show_error("Cannot open recording", str(e))
            return False
        except Exception as e:  # a reader bug must not take the window down
            self.show_error("Cannot open recording", f"{path}: {type(e).__name__}: {e}")
            return False
        self._start_player(playback, path, Path(path).name)
        freeze_heap_once()  # the reader's and the stages' modules are imported now
        self.timeline.known_duration_s = info.duration_us / 1e6 if info.duration_us else None
        self.objects_panel.read_back_from = (lambda: open_recording(path), lambda: self.pipeline_panel.pipeline)
        self.scanner = ScanThread(lambda: open_for_ui(path), seek_index=playback.seek_index,
                                  busy=lambda: self.playing)
        self.scanner.scanned.connect(self._on_scanned)
        self.scanner.progress.connect(self._on_scan_progress)
        self.scanner.failed.connect(lambda msg: self.statusBar().showMessage(f"timeline: {msg}"))
        self.scanner.start()
        self._add_recent(path)
        has_frames = playback.has_frames
        i = self.mode_box.findData("frame")
        self.mode_box.model().item(i).setEnabled(has_frames)
        if not has_frames and self.mode_box.currentData() == "frame":
            self.mode_box.setCurrentIndex(0)
        self._remember_preset(path, playback.width, playback.height, self.config)
        self.statusBar().showMessage(
            f"{path}: {playback.width}x{playback.height}" + (", with frames" if has_frames else "")
            + f"; pipeline {Path(self.config).stem} ({self.preset_reason})"
        )
        return True

    def _start_player(self, playback: Playback, path: str, title: str) -> None:
        """Show ``playback`` (a recording or a live stream) in place of what was shown."""
        self._stop_threads()
        if self.wizard is not None:  # it calibrates the previous recording
            self.wizard.close()
            self.wizard = None
        self.playing = playback.live
        self._update_play_button()
        self.path = path
        self.playback = playback
        self.last_frame = None
        self.timeline.t_first = None
        self.timeline.known_duration_s = None
        self.objects_panel.clear()
        self.objects_panel.source = path
        self.objects_panel.read_back_from = None
        self.stats_panel.reset()
        self.scan = None
        self.setWindowTitle(f"evsort — {title}")
        self.player = PlayerThread(playback)
        self.player.mode = self.mode_box.currentData()
        self.player.speed = self.speed.value()
        self.player.frame_ready.connect(self._on_frame)
        self.player.edit_done.connect(self._edit_done)
        self.player.failed.connect(lambda msg: self.show_error("Processing stopped", msg))
        self.player.start()

    def open_source(self, url: str, *, stall_s: float = 10.0, connect_s: float = 10.0) -> bool:
        """Show and sort a live DV network stream (``tcp://HOST:PORT``) through the current pipeline.

        The stream is read in the background (:class:`~evsort.inspection.live_feed.LiveFeed`);
        the player processes what arrived and shows the newest time. It cannot be sought, and its
        objects cannot be read back for an export once their events were let go. The stream ends
        when the server closes it, or after ``stall_s`` seconds without events.
        """
        from evsort.inspection.io.network import NetworkSource
        from evsort.inspection.live_feed import LiveFeed

        try:
            feed = LiveFeed(NetworkSource(url, stall_s=stall_s, connect_s=connect_s))
        except EvsortError as e:
            self.show_error("Cannot open live stream", str(e))
            return False
        try:
            playback = Playback(lambda: feed, self.pipeline_panel.pipeline,
                                accumulation_us=self.accumulation.value() * 1000)
        except EvsortError as e:
            feed.close()
            self.show_error("Cannot open live stream", str(e))
            return False
        self._start_player(playback, url, f"live {url}")
        self.statusBar().showMessage(f"live {url}: {playback.width}x{playback.height}, waiting for events…")
        return True

    def _show_live(self, live: dict) -> None:
        """The live stream's state in the status bar: keeping up, behind, dropping pictures, ended."""
        if live["ended_by"] is not None:
            how = {"closed": "the server closed it", "stalled": "no events came", "stopped": "stopped"}
            text = f"live {live['url']}: ended ({how.get(live['ended_by'], live['ended_by'])})"
            if live.get("after_close"):
                text += f"; {live['after_close']} batches came after the reader reported the close (kept)"
        else:
            behind = live["behind_ms"]
            text = f"live {live['url']}" + (f": display {behind:.0f} ms behind the stream" if behind is not None
                                             else ": waiting for events")
        text += f"; {live['received']:,} events"
        if live["dropped_frames"]:
            text += f"; {live['dropped_frames']} frames dropped (the view could not keep up)"
        self.statusBar().showMessage(text)

    # presets per recording -------------------------------------------------------------------------
    def _memory(self, key: str) -> dict:
        try:
            v = json.loads(str(self.settings.value(key, "{}")))
        except ValueError:  # a hand-edited settings file: start afresh
            return {}
        return v if isinstance(v, dict) else {}

    def _remember_preset(self, path: str, width: int, height: int, preset: str) -> None:
        by_file = self._memory("presets/by_file")
        by_file[str(Path(path).resolve())] = preset
        if len(by_file) > MAX_REMEMBERED:
            by_file = dict(list(by_file.items())[-MAX_REMEMBERED:])
        self.settings.setValue("presets/by_file", json.dumps(by_file))
        by_sensor = self._memory("presets/by_sensor")
        by_sensor[sensor_key(width, height)] = preset
        self.settings.setValue("presets/by_sensor", json.dumps(by_sensor))

    def _use_matching_preset(self, path: str, info) -> None:
        """Switch to the preset that matches the recording (see :mod:`evsort.inspection.preset_choice`)."""
        choice = choose_preset(path, info.width, info.height, info.metadata,
                               remembered=self._memory("presets/by_file"),
                               by_sensor=self._memory("presets/by_sensor"), last=self.config)
        self.preset_reason = choice.reason
        if choice.preset != self.config:
            self._opening = True  # not a choice of the user's for the previous file
            try:
                self.use_preset(choice.preset)
            finally:
                self._opening = False

    def _pipeline_for(self, config: str) -> Pipeline:
        """The preset or file ``config`` with the window's model in its classifier stage (sorters then on)."""
        if self.model_path is None:
            return Pipeline.load(config)
        from evsort.inspection.batch import prepare_pipeline

        return prepare_pipeline(config, model=self.model_path)

    def use_preset(self, config: str) -> None:
        """Replace the pipeline by a preset or file (with the window's model, when one is chosen)."""
        if self.model_path is None:
            self.pipeline_panel.load(config)
            return
        try:
            pipe = self._pipeline_for(config)
        except EvsortError as e:
            self.pipeline_panel.error.setText(str(e))
            return
        self.pipeline_panel.pipeline = pipe
        self.pipeline_panel.refresh()
        self.pipeline_panel.pipeline_replaced.emit(pipe, str(config))

    def load_model(self, path: str) -> bool:
        """Use a classifier model in the current preset; its classes, method and metrics go to the status bar."""
        try:
            from evsort.inspection.models import read_model_file

            meta = read_model_file(path, tensors=False).metadata
        except (EvsortError, ImportError) as e:
            self.show_error("Cannot load model", str(e))
            return False
        self.model_path = str(path)
        self.use_preset(self.config)
        acc = ((meta.get("metrics") or {}).get("test") or {}).get("accuracy")
        self.model_info = meta
        rep = (meta.get("input") or {}).get("representation")
        text = f"model {Path(path).name}: {meta.get('method')} on {rep}, classes {', '.join(meta.get('classes') or [])}"
        self.statusBar().showMessage(text + (f", test accuracy {acc:.3f}" if acc is not None else ""))
        return True

    def _model_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Load classifier model", "", "Models (*.safetensors)")
        if path:
            self.load_model(path)

    def show_error(self, title: str, message: str) -> None:
        self.statusBar().showMessage(message)
        box = QMessageBox(QMessageBox.Critical, title, message, QMessageBox.Ok, self)
        box.setObjectName("error_dialog")
        box.setModal(False)
        box.show()
        self.last_error = message

    def _add_recent(self, path: str) -> None:
        recent = [p for p in self.recent_files() if p != path]
        recent.insert(0, path)
        self.settings.setValue("recent_files", recent[:MAX_RECENT])
        self._fill_recent()

    def recent_files(self) -> list[str]:
        v = self.settings.value("recent_files", [])
        if isinstance(v, str):
            v = [v]
        return [str(p) for p in (v or [])]

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        for p in self.recent_files():
            a = self.recent_menu.addAction(p)
            a.triggered.connect(lambda _=False, p=p: self.open_file(p))
        self.recent_menu.setEnabled(bool(self.recent_files()))

    def dragEnterEvent(self, ev) -> None:
        if ev.mimeData().hasUrls():
            ev.acceptProposedAction()

    def dropEvent(self, ev) -> None:
        urls = [u for u in ev.mimeData().urls() if u.isLocalFile()]
        if urls:
            self.open_file(urls[0].toLocalFile())

    # player -----------------------------------------------------------------------------------------
    def toggle_play(self) -> None:
        if self.player is None:
            return
        self.playing = not self.playing
        if self.playing:
            self.player.play()
        else:
            self.player.pause()
        self._update_play_button()

    def play(self) -> None:
        if self.player is not None and not self.playing:
            self.toggle_play()

    def pause(self) -> None:
        if self.player is not None and self.playing:
            self.toggle_play()

    def _update_play_button(self) -> None:
        self.play_button.setText("⏸ Pause" if self.playing else "▶ Play")

    def step(self) -> None:
        if self.player is not None:
            self.player.step()

    def step_back(self) -> None:
        span = self.pipeline_panel.pipeline.settings.packet_us or 500
        self.seek_relative(-span)

    def seek_relative(self, dt_us: int) -> None:
        if self.last_frame is not None and self.last_frame.t_us is not None:
            self.seek(max(self._t_first(), self.last_frame.t_us + dt_us))

    def _t_first(self) -> int:
        if self.scan and self.scan.get("t_first") is not None:
            return int(self.scan["t_first"])
        if self.last_frame is not None and self.last_frame.t_first is not None:
            return int(self.last_frame.t_first)
        return 0

    def seek(self, t_us: int) -> None:
        if self.player is not None:
            self.player.seek(int(t_us))

    def set_mode(self, mode: str) -> None:
        if self.player is not None:
            self.player.set_mode(mode)

    def _accumulation_changed(self) -> None:
        if self.player is not None:
            self.player.set_accumulation(self.accumulation.value() * 1000)

    def _overlay(self, key: str, on: bool) -> None:
        self.view.overlays_on[key] = on
        if self.last_frame is not None:
            self._draw_overlays(self.last_frame)

    def _on_frame(self, vf: ViewFrame) -> None:
        t_in = time.perf_counter()
        try:
            self.last_frame = vf
            self.view.set_image(vf.image, vf.mode, vf.rgb32)
            if vf.samples:
                self.objects_panel.add_samples(vf.samples)
            if vf.decisions:
                self.objects_panel.add_decisions(vf.decisions)
            self._draw_overlays(vf)
            self.timeline.set_time(vf.t_us)
            if vf.t_first is not None and self.timeline.t_first is None:
                self.timeline.t_first = vf.t_first
                self.objects_panel.set_t_first(vf.t_first)
            t0 = self._t_first()
            t = f"{(vf.t_us - t0) / 1000:.1f} ms" if vf.t_us is not None else "–"
            self.time_label.setText(t + (" (end)" if vf.ended else ""))
            self.count_label.setText(
                f"{vf.events_shown} events shown of {vf.events_raw} raw in {self.accumulation.value()} ms"
            )
            self.stats_panel.update_meters(vf.meters)
            if vf.live is not None:
                self._show_live(vf.live)
            if vf.error and vf.error != self._shown_error:
                self.show_error("Processing stopped", vf.error)
            self._shown_error = vf.error
            if self.playing and vf.ended:
                self.playing = False
            self._update_play_button()
        finally:
            if self.player is not None:
                self.player.drawn()
            self.frame_handling_ms.append((time.perf_counter() - t_in) * 1e3)

    def _draw_overlays(self, vf: ViewFrame) -> None:
        hot = vf.hot_pixels
        if self._preview_mask is not None:
            hot = self._preview_mask.pixels
        self.view.set_hot_pixels(hot)
        objs = self.objects_panel.store.at(vf.t_us) if vf.t_us is not None else []
        self.view.set_objects(objs, vf.t_us)
        self.view.set_sorters(vf.sorters, self._firing(vf))

    def _firing(self, vf: ViewFrame) -> list[tuple[int, tuple[int, ...]]]:
        """``(sorter index, nozzles)`` whose valves are open at the displayed time."""
        if not vf.sorters or vf.t_us is None:
            return []
        ids = [g["id"] for g in vf.sorters]
        out = []
        for o in self.objects_panel.store.objects:
            d = o.decision
            if d is None or d.actuate_at_us is None or not d.nozzles or d.action not in ("eject", "unsure"):
                continue
            k = ids.index(d.source) if d.source in ids else 0
            if d.actuate_at_us <= vf.t_us <= d.actuate_at_us + vf.sorters[k]["pulse_us"]:
                out.append((k, tuple(d.nozzles)))
        return out

    def _on_scan_progress(self, part: dict) -> None:
        if self.scan is None and part["t_first"] is not None:
            self.timeline.set_rate(part["t_first"], part["bin_us"], part["counts"], partial=True)
            self.statusBar().showMessage(f"{self.path}: reading for the timeline… {part['events']:,} events so far")

    def _on_scanned(self, scan: dict) -> None:
        self.scan = scan
        if scan["t_first"] is None:
            self.statusBar().showMessage(f"{self.path}: no events")
            return
        self.timeline.set_rate(scan["t_first"], scan["bin_us"], scan["counts"])
        self.objects_panel.set_t_first(scan["t_first"])
        dur = (scan["t_last"] - scan["t_first"]) / 1e6
        self.statusBar().showMessage(f"{self.path}: {scan['events']} events over {dur:.3f} s"
                                     + (f", {scan['frames']} frames" if scan["frames"] else ""))

    # pipeline ---------------------------------------------------------------------------------------
    def _apply_edit(self, fn, tag) -> None:
        if self.player is not None:
            self.player.edit(fn, tag)
            return
        try:
            fn(self.pipeline_panel.pipeline)
        except EvsortError as e:
            self._edit_done(tag, str(e))
        else:
            self._edit_done(tag, None)

    def _edit_done(self, tag, error) -> None:
        self.pipeline_panel.edit_finished(tag, error)
        if error is None:
            self._class_keys_from_model(self.pipeline_panel.pipeline)  # the model file may be another now

    def _class_keys_from_model(self, pipeline: Pipeline) -> None:
        """Name the objects panel's label keys after the classes of the pipeline's classifier model, if it has one.

        Corrections typed with the keys then use the names the classifier predicts.
        """
        from evsort.inspection.stages import StageKind

        for step in pipeline.enabled_steps():
            model = getattr(step.stage.config, "model", None) if step.kind is StageKind.CLASSIFIER else None
            if not model:
                continue
            path = Path(model)
            if not path.is_absolute() and pipeline.base_dir is not None:
                path = pipeline.base_dir / path
            try:
                from evsort.inspection.models import read_model_file

                classes = read_model_file(path, tensors=False).metadata.get("classes") or []
            except (EvsortError, ImportError, OSError):
                return  # the stage itself reports a model it cannot read
            if classes:
                self.objects_panel.classes_edit.setText(", ".join(str(c) for c in classes))
            return

    def _pipeline_replaced(self, pipeline: Pipeline, source: str) -> None:
        self._class_keys_from_model(pipeline)
        self.config = source
        self.settings.setValue("last_preset", source)
        if self.path is not None and self.playback is not None and not self._opening:
            # the user picked it for this recording: open it with this one next time
            self._remember_preset(self.path, self.playback.width, self.playback.height, source)
        if self.player is not None:
            def swap(pb, pipeline=pipeline):
                pb.pipeline = pipeline
                pb.changed()

            self.player.call(swap)

    def open_training(self):
        """The train/evaluate dialog; a saved model can be used here at once."""
        from .train_dialog import TrainDialog

        dlg = TrainDialog(self)
        dlg.model_saved.connect(self.load_model)
        self.train_dialog = dlg
        dlg.show()
        return dlg

    def open_batch(self):
        """The batch dialog, with this window's preset and model filled in."""
        from .batch_dialog import BatchDialog

        dlg = BatchDialog(self, preset=self.config, model=self.model_path)
        if self.path:
            dlg.set_inputs([self.path])
        self.batch_dialog = dlg
        dlg.show()
        return dlg

    # calibration ------------------------------------------------------------------------------------
    def open_calibration(self) -> CalibrationWizard | None:
        if self.path is None:
            self.show_error("Hot-pixel calibration", "open a recording first")
            return None
        path = self.path
        duration = 1.0
        if self.scan and self.scan.get("t_last") is not None:
            duration = (self.scan["t_last"] - self.scan["t_first"]) / 1e6
        w = CalibrationWizard(lambda: open_recording(path), duration, self)
        a, b = 0.0, min(duration, max(duration / 4, 0.001))
        w.set_span(a, b)
        self.timeline.show_span(a, b)
        self.timeline.span_changed.connect(w.set_span)
        w.span_picked.connect(self.timeline.show_span)
        w.preview.connect(self._preview)
        w.use_mask.connect(self.use_hot_pixel_mask)
        w.finished.connect(self._calibration_closed)
        self.wizard = w
        w.show()
        return w

    def _preview(self, mask) -> None:
        self._preview_mask = mask
        if self.last_frame is not None:
            self._draw_overlays(self.last_frame)

    def _calibration_closed(self) -> None:
        self.timeline.hide_span()
        try:
            self.timeline.span_changed.disconnect()
        except (RuntimeError, TypeError):
            pass
        self._preview_mask = None
        if self.last_frame is not None:
            self._draw_overlays(self.last_frame)

    def use_hot_pixel_mask(self, path: str) -> None:
        """Set the mask file of the pipeline's hot_pixels stage (adding the stage first when missing)."""
        def do(p, path=path):
            if not any(s.use == "hot_pixels" for s in p.steps):
                p.insert(0, "hot_pixels")
            sid = next(s.id for s in p.steps if s.use == "hot_pixels")
            p.set(sid, "mask", path)

        self._apply_edit(do, ("use_mask", path))

    # screenshots and settings -----------------------------------------------------------------------
    def grab_png(self, path: str | Path, *, from_screen: bool = False) -> Path:
        """Save the window as a PNG: rendered from the widgets, or ``from_screen`` as the display server shows it.

        ``from_screen`` reads the pixels back from the screen (on X11 the server's own copy of the
        window), so it shows whether a real window was mapped and painted — a check the offscreen
        platform cannot make.
        """
        path = Path(path)
        if from_screen:
            from PySide6.QtWidgets import QApplication

            QApplication.processEvents()
            image = self.screen().grabWindow(self.winId())
        else:
            image = self.grab()
        if not image.save(str(path), "PNG"):
            from evsort.inspection.errors import ConfigError

            raise ConfigError(f"--screenshot {path}: cannot write the PNG there")
        return path

    def _screenshot_dialog(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Save screenshot", "evsort.png", "PNG (*.png)")
        if path:
            self.grab_png(path)

    def _restore_player_settings(self) -> None:
        st = self.settings
        try:
            self.speed.setValue(float(st.value("speed", 1.0)))
            self.accumulation.setValue(int(st.value("accumulation_ms", 10)))
        except (TypeError, ValueError):  # a hand-edited settings file: keep the defaults
            pass
        i = self.mode_box.findData(st.value("view", "events"))
        if i >= 0:
            self.mode_box.setCurrentIndex(i)
        for key in OVERLAYS:
            on = str(st.value(f"overlay/{key}", "true")).lower() != "false"
            self.view.overlays_on[key] = on
            self._overlay_actions[key].setChecked(on)

    def closeEvent(self, ev) -> None:
        self.settings.setValue("speed", self.speed.value())
        self.settings.setValue("accumulation_ms", self.accumulation.value())
        self.settings.setValue("view", self.mode_box.currentData())
        for key, on in self.view.overlays_on.items():
            self.settings.setValue(f"overlay/{key}", "true" if on else "false")
        self.settings.setValue("geometry", self.saveGeometry())
        self.settings.setValue("window_state", self.saveState())
        self.settings.setValue("last_preset", self.config)
        self.settings.sync()
        self._stop_threads()
        self.objects_panel.stop_export()
        self.rerun.close()
        super().closeEvent(ev)

    def _stop_threads(self) -> None:
        for t in (self.player, self.scanner):
            if t is not None:
                t.stop()
        self.player = self.scanner = None

    def wait_scan(self, timeout_ms: int = 60_000) -> dict | None:
        """Process events until the timeline's scan of the recording is done."""
        from PySide6.QtCore import QCoreApplication, QElapsedTimer

        timer = QElapsedTimer()
        timer.start()
        while self.scan is None and self.scanner is not None and timer.elapsed() < timeout_ms:
            QCoreApplication.processEvents()
            QThread.msleep(5)
        QCoreApplication.processEvents()
        return self.scan

    def wait_frame(self, predicate=lambda vf: True, timeout_ms: int = 20_000) -> ViewFrame | None:
        """Process events until a frame satisfying ``predicate`` arrived (headless use and tests)."""
        from PySide6.QtCore import QCoreApplication, QElapsedTimer

        timer = QElapsedTimer()
        timer.start()
        start = self.last_frame
        while timer.elapsed() < timeout_ms:
            QCoreApplication.processEvents()
            vf = self.last_frame
            if vf is not None and vf is not start and predicate(vf):
                return vf
            QThread.msleep(5)
        return None
