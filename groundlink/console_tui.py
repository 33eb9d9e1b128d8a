"""The console's terminal UI (textual): live alerts, systems heard, acknowledgement (groundlink.console).

Two tables over a :class:`~groundlink.console.ConsoleState` polled four times a second: alerts (newest
at the bottom, the cursor follows new ones; severity coloured: CRITICAL and worse bold red, ERROR red,
WARNING orange) and systems heard with their heartbeat age (grey past 3 s, red past 10 s). Keys: ``a``
acknowledges the highlighted alert, ``A`` all of them, ``q`` quits.
"""

from __future__ import annotations

import time

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.widgets import DataTable, Footer, Header, Static

from groundlink.alerts import severity_name
from groundlink.console import ConsoleAlert, ConsoleState

__all__ = ["ConsoleApp"]

_SEVERITY_STYLE = {0: "bold red", 1: "bold red", 2: "bold red", 3: "red", 4: "dark_orange", 5: "yellow"}
# fixed widths (characters): the table never reflows while alerts arrive
ALERT_COLUMNS = {"Time": 8, "Severity": 9, "Level": 10, "Track": 14, "Behaviour": 40, "Position": 18,
                 "From": 8, "Ack": 12}
SYSTEM_COLUMNS = {"System": 6, "Component": 9, "Role": 14, "Heartbeat age": 13}


def _hms(wall_s: float) -> str:
    return time.strftime("%H:%M:%S", time.localtime(wall_s))


def _ack_cell(row: ConsoleAlert) -> Text:
    if row.acked_wall_s is None:
        return Text("NEW", style="bold reverse") if row.is_alert else Text("")
    return Text(f"ACK {_hms(row.acked_wall_s)}", style="green")


def _cells(row: ConsoleAlert) -> list:
    style = _SEVERITY_STYLE.get(row.severity, "")
    if row.is_alert:
        pos = f"{row.lat_deg:.5f},{row.lon_deg:.5f}"
        fields = [row.level.upper(), row.track, Text(row.behaviour), pos]
    else:
        fields = ["-", "", Text(row.text), ""]  # never markup: the text comes off the wire
    return [_hms(row.wall_s), Text(severity_name(row.severity), style=style), *fields,
            f"{row.src_system}/{row.src_component}", _ack_cell(row)]


class ConsoleApp(App):
    """The alert console (module doc)."""

    TITLE = "groundwatch alert console"
    CSS = """
    #alerts { height: 2fr; }
    #systems { height: 1fr; }
    .caption { height: 1; color: $text-muted; }
    """
    BINDINGS = [
        Binding("a", "ack", "Acknowledge"),
        Binding("A", "ack_all", "Acknowledge all"),
        Binding("q", "quit", "Quit"),
    ]

    def __init__(self, state: ConsoleState, listening_on: str):
        super().__init__()
        self.state = state
        self.listening_on = listening_on
        self._shown = 0

    def compose(self) -> ComposeResult:
        yield Header(show_clock=True)
        yield Static("", id="status", classes="caption")
        yield DataTable(id="alerts", cursor_type="row", zebra_stripes=True)
        yield Static("Systems heard", classes="caption")
        yield DataTable(id="systems", cursor_type="none")
        yield Footer()

    def on_mount(self) -> None:
        alerts = self.query_one("#alerts", DataTable)
        for c, width in ALERT_COLUMNS.items():
            alerts.add_column(c, key=c, width=width)
        systems = self.query_one("#systems", DataTable)
        for c, width in SYSTEM_COLUMNS.items():
            systems.add_column(c, key=c, width=width)
        self.sub_title = f"listening on {self.listening_on}"
        self.refresh_tables()
        self.set_interval(0.25, self.refresh_tables)
        alerts.focus()

    def refresh_tables(self) -> None:
        alerts = self.query_one("#alerts", DataTable)
        new = self.state.rows(self._shown)
        for row in new:
            alerts.add_row(*_cells(row), key=str(row.index))
        if new:
            self._shown += len(new)
            alerts.move_cursor(row=alerts.row_count - 1)
        systems = self.query_one("#systems", DataTable)
        systems.clear()
        now = time.monotonic()
        for h in self.state.heard():
            age = now - h.last_heartbeat_mono_s
            style = "red" if age > 10 else ("grey50" if age > 3 else "green")
            systems.add_row(str(h.sysid), str(h.compid), h.role, Text(f"{age:5.1f} s", style=style))
        n = len(self.state.alerts())
        self.query_one("#status", Static).update(
            f"{n} alert{'s' * (n != 1)}, {self.state.unacknowledged()} unacknowledged   "
            "a: acknowledge  A: acknowledge all  q: quit"
        )

    def _set_acked(self, index: int) -> None:
        alerts = self.query_one("#alerts", DataTable)
        row = self.state.rows(index)[0]
        alerts.update_cell(str(index), "Ack", _ack_cell(row))

    def action_ack(self) -> None:
        alerts = self.query_one("#alerts", DataTable)
        if alerts.row_count == 0:
            return
        key = alerts.coordinate_to_cell_key(alerts.cursor_coordinate).row_key.value
        if self.state.acknowledge(int(key), time.time()):
            self._set_acked(int(key))
        self.refresh_tables()

    def action_ack_all(self) -> None:
        for row in self.state.rows():
            if row.is_alert and self.state.acknowledge(row.index, time.time()):
                self._set_acked(row.index)
        self.refresh_tables()
