"""The statistics dock: rates every frame, the table redrawn only when it can be seen, changed cells only."""

from __future__ import annotations

from evsort.inspection.playback import MeterSnapshot


def _snaps():
    return [MeterSnapshot(0, [("(source)", "source", 0, 0), ("stc", "filter", 0, 0)], 0),
            MeterSnapshot(500_000, [("(source)", "source", 1000, 1000), ("stc", "filter", 1000, 250)], 2)]


def test_hidden_panel_computes_rates_but_draws_nothing_until_shown(qtbot):
    from evsort.app.gui.stats_panel import StatsPanel

    panel = StatsPanel()
    qtbot.addWidget(panel)
    for s in _snaps():
        panel.update_meters(s)
    assert panel.last == [("(source)", "source", 2000.0, 2000.0), ("stc", "filter", 2000.0, 500.0)]
    assert panel.objects_per_s == 4.0
    assert panel.table.rowCount() == 0  # not visible: no table work
    panel.show()
    qtbot.waitUntil(lambda: panel.table.rowCount() == 2)
    assert [panel.table.item(1, j).text() for j in range(4)] == ["stc", "2.0 k/s", "500 /s", "25.0 %"]
    assert panel.objects.text() == "objects: 4.0 /s"
    item = panel.table.item(1, 0)
    panel.redraw()
    assert panel.table.item(1, 0) is item  # cells are reused, not replaced


def test_a_statistics_tab_behind_the_objects_tab_is_drawn_when_raised(qtbot, window):
    panel = window.stats_panel
    qtbot.waitUntil(lambda: window.objects_panel.isVisible())
    assert not panel.seen()  # tabified behind the objects dock
    for s in _snaps():
        panel.update_meters(s)
    assert panel.last and panel.table.rowCount() == 0
    window.docks["statistics"].raise_()
    qtbot.waitUntil(lambda: panel.table.rowCount() == 2)
    assert panel.table.item(1, 3).text() == "25.0 %"
