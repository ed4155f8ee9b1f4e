"""The Replay folder (``ctr-teleop replay``): the timeline (a slider and a box to type the time in), play /
pause and the speed; the timeline follows the replay time."""

from __future__ import annotations

import html
import time

import viser

from app.live.replay.session import SPEEDS
from app.live.view.tabs.common import Callbacks


class ReplayPanel:
    def __init__(self, g, session, callbacks: Callbacks):
        s = self.session = session
        self.callbacks = callbacks
        self._shown = None  # the replay time last put on the slider
        with g.add_folder("Replay"):
            self.md_replay = g.add_markdown(
                f"replaying `{html.escape(s.name)}`: {len(s.rlog)} steps, {s.duration:.2f} s (commands are "
                "refused: a replay changes nothing)"
            )
            self.sl_time = g.add_slider(
                "Time (s)", min=s.t0, max=s.t0 + max(s.duration, 1e-3), step=0.005, initial_value=s.t0
            )
            self.btn_play_replay = g.add_button("Play the replay", icon=viser.Icon.PLAYER_PLAY)
            self.dd_speed = g.add_dropdown("Speed", tuple(f"{v:g}×" for v in SPEEDS), initial_value="1×")

        async def seek(event: viser.GuiEvent) -> None:
            # On the event loop, right after viser stored the client's value: a threaded callback could read the
            # slider after the render thread had put the replay time back on it, and lose what was typed.
            value = float(event.target.value)
            callbacks.events.append((time.perf_counter(), "Time (s)", value))
            s.seek(value)  # finite and in range: client_guard.ClientGuard refuses any other slider value

        self.sl_time.on_update(seek)
        self.btn_play_replay.on_click(callbacks(lambda e: s.set_playing(not s.playing)))
        self.dd_speed.on_update(callbacks(lambda e: s.set_speed(float(self.dd_speed.value.rstrip("×")))))

    def sync(self) -> None:
        """The timeline follows the replay time; the play button says what a click does."""
        s = self.session
        with self.callbacks.syncing():
            t = round(s.time_now(), 3)
            # only when the replay time moved: a slider the user has just moved is theirs until its seek lands
            if t != self._shown and abs(self.sl_time.value - t) > 1e-3:
                self.sl_time.value = t
            self._shown = t
            label = "Pause the replay" if s.playing else "Play the replay"
            if self.btn_play_replay.label != label:
                self.btn_play_replay.label = label
                self.btn_play_replay.icon = viser.Icon.PLAYER_PAUSE if s.playing else viser.Icon.PLAYER_PLAY
