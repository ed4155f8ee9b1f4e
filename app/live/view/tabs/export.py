"""The Export tab: the session log's path and size, and links that download each export through the API."""

from __future__ import annotations

LINKS = (
    ("log.parquet", "Parquet (compact, columnar: pyarrow, installed here; pandas or polars if you have them)"),
    ("log.csv", "CSV (metadata lines, header, a row per step)"),
    ("log.json", "JSON (columnar)"),
    ("log.mcap", "MCAP (Foxglove, ROS 2 tools)"),
    ("events.json", "events (commands applied or refused, snaps, re-syncs, presets)"),
)


class ExportTab:
    def __init__(self, g, session, api_port: int | None):
        self.session = session
        self.md_log = g.add_markdown("")
        self.html_export = g.add_html(export_html(api_port))

    def draw(self, snap) -> None:
        self.md_log.content = (
            f"Session log: `{snap.log_path}` · {snap.log_rows} steps · {self.session.log.events_recorded} "
            "events; one log for the whole session (presets included), written as it runs."
        )


def export_html(api_port: int | None) -> str:
    """The links; the page (static/viewer-extras.js) sends them to the API's port with the token."""
    if api_port is None:
        return "<div>Exports are served by the API (ctr-teleop serve).</div>"
    items = "".join(
        f'<li><a href="#" data-ctr-api="api/{path}" style="color:#228be6">Download {path}</a> — {what}</li>'
        for path, what in LINKS
    )
    return f'<ul style="padding-left:1.2em;line-height:1.8">{items}</ul>'
