"""The Tubes tab: the robot as a tube file (TOML) to edit, check (can it snap in its joint range?) and apply."""

from __future__ import annotations

import base64
import html

import viser

from app.live.control.pool import Busy
from app.live.view.tabs.common import Callbacks
from ctr_core import presets, tubefile


class TubesTab:
    def __init__(self, g, session, snap, callbacks: Callbacks):
        self.session = session
        g.add_markdown(
            "The robot as a tube file (TOML, innermost tube first, units in the keys; `--tubes` and "
            "`PUT /api/robot` take the same). **Check** validates it and tells whether the set can snap in its "
            "joint range; **Apply** restarts the robot at home with it, in a new session log."
        )
        self.txt_tubes = g.add_text("Tube file", tube_text(snap.preset), multiline=True)
        self.btn_check = g.add_button("Check", icon=viser.Icon.CHECKLIST)
        self.btn_apply = g.add_button("Apply (restart at home, new log)", icon=viser.Icon.PLAYER_PLAY)
        self.md_tubes = g.add_markdown("")
        self.html_tubes = g.add_html(tube_download(self.txt_tubes.value))
        self.btn_check.on_click(callbacks(self._check))
        self.btn_apply.on_click(callbacks(self._apply))
        self.txt_tubes.on_update(lambda e: setattr(self.html_tubes, "content", tube_download(self.txt_tubes.value)))

    def _check(self, e) -> None:
        self.md_tubes.content = "checking …"
        text = self.txt_tubes.value
        self.html_tubes.content = tube_download(text)
        try:
            tubes, limits = tubefile.parse(text, "toml", "the tube file")
        except ValueError as exc:
            self.md_tubes.content = f"**Refused:** {html.escape(str(exc))}"
            raise
        if tubes.n < 2:
            self.md_tubes.content = f"**Valid**, {tubes.n} tube: one tube cannot snap."
            return
        try:
            verdict = self.session.check_tubes(tubes, limits).summary()
        except Busy as exc:
            self.md_tubes.content = f"**Busy:** {html.escape(str(exc))}; try again in {exc.retry_after} s"
            return
        self.md_tubes.content = f"**Valid**, {tubes.n} tubes. " + verdict

    def _apply(self, e) -> None:
        text = self.txt_tubes.value
        self.html_tubes.content = tube_download(text)
        try:
            name = self.session.apply_robot(text, wait=False)
        except ValueError as exc:
            self.md_tubes.content = f"**Refused:** {html.escape(str(exc))}"
            raise
        self.md_tubes.content = f"applied: **{html.escape(name)}**, at home, in a new session log"

    def new_robot(self, snap) -> None:
        self.txt_tubes.value = tube_text(snap.preset)  # a new robot: the editor shows it


def tube_text(preset: str) -> str:
    return tubefile.dumps(presets.get(preset), presets.limits(preset))


def tube_download(text: str) -> str:
    """A link that downloads the text in the editor as a .toml file (no server round trip)."""
    data = base64.b64encode(text.encode("utf-8")).decode()
    return (
        f'<a download="tubes.toml" href="data:application/toml;base64,{data}" style="color:#228be6">'
        "Download this tube file (tubes.toml)</a>"
    )
