"""What ``teleop record`` shows while it runs, the keys it reads, and its closing summary.

- :class:`TerminalControls` (stdin and stdout are a terminal): a status block redrawn a few
  times a second (per-stream rate, counts, drops, invalid; episode; elapsed) and single
  keys read in cbreak mode (the terminal's settings are restored on exit): space starts/stops
  an episode, ``r`` re-records the episode in progress, ``q`` quits.
- :class:`LogControls` (no terminal): one plain line every few seconds on stderr.
- :func:`format_summary`: the closing report (files, per-stream counts, drops, invalid,
  unknown keys).
"""

from __future__ import annotations

import collections
import os
import select
import shutil
import sys
import time
from typing import TextIO

from teleop_aog.recorder.messages import key_of_invalid
from teleop_aog.recorder.record import Controls, Recorder, RecordResult

KEYS = {" ": "episode", "r": "restart", "q": "quit"}
HELP_LINE = "[space] start/stop episode   [r] re-record this episode   [q] quit"


class RateMeter:
    """Messages per second per key over a sliding window of about ``window_s``."""

    def __init__(self, window_s: float = 1.0):
        self._window_s = window_s
        self._snapshots: collections.deque[tuple[float, dict[str, int]]] = collections.deque()

    def update(self, now_s: float, counts: dict[str, int]) -> dict[str, float]:
        self._snapshots.append((now_s, dict(counts)))
        while len(self._snapshots) > 2 and now_s - self._snapshots[1][0] >= self._window_s:
            self._snapshots.popleft()
        then, old = self._snapshots[0]
        span = now_s - then
        if span <= 0:
            return dict.fromkeys(counts, 0.0)
        return {key: (n - old.get(key, 0)) / span for key, n in counts.items()}


def _totals(recorder: Recorder, attr: str) -> dict[str, int]:
    total: dict[str, int] = {}
    for stats in recorder.live_stats():
        for key, n in getattr(stats, attr).items():
            total[key] = total.get(key, 0) + n
    return total


def _episode_text(recorder: Recorder) -> str:
    if recorder.in_episode:
        return f"episode {recorder.episode} RECORDING"
    if recorder.episode is None:
        return "no episode yet"
    return f"episode {recorder.episode} ended ({recorder.result.episodes_done} done)"


def _clock(seconds: float) -> str:
    minutes, sec = divmod(seconds, 60)
    return f"{int(minutes):02d}:{sec:04.1f}"


def status_lines(recorder: Recorder, rates: dict[str, float], note: str = "") -> list[str]:
    """The live status block (pure text; TerminalControls draws it)."""
    elapsed = time.monotonic() - recorder.started
    current = recorder.current_name or "-"
    drops, invalid = _totals(recorder, "drops"), _totals(recorder, "invalid")
    lines = [
        f"teleop record  {_episode_text(recorder)}  elapsed {_clock(elapsed)}",
        f"  file {current}  ({len(recorder.result.files)} closed, {len(recorder.result.discarded)} discarded)"
        f"  in {recorder.options.out_dir}",
    ]
    keys = sorted(recorder.received)
    width = max([len(k) for k in keys] + [6])
    lines.append(f"  {'stream':<{width}} {'Hz':>7} {'count':>9} {'drops':>6} {'invalid':>7}")
    for key in keys:
        lines.append(f"  {key:<{width}} {rates.get(key, 0.0):>7.1f} {recorder.received[key]:>9} "
                     f"{drops.get(key, 0):>6} {invalid.get(key, 0):>7}")
    if not keys:
        lines.append("  (nothing received yet)")
    gaps = [gap for stats in recorder.live_stats() for gap in stats.gaps]
    if gaps:
        lines.append(f"  GAPS: {sum(g.count for g in gaps)} samples lost in {len(gaps)} gap(s), last on {gaps[-1].stream}")
    lines.append(f"  {HELP_LINE}")
    lines.append(f"  {note}" if note else "")
    return lines


class TerminalControls(Controls):
    """Interactive status and keys for a terminal (stdin and stdout both TTYs)."""

    def __init__(self, stdin: TextIO = sys.stdin, stdout: TextIO = sys.stdout, refresh_s: float = 0.25):
        self._in, self._out = stdin, stdout
        self._refresh_s = refresh_s
        self._saved = None
        self._drawn = 0
        self._last_draw = 0.0
        self._rates = RateMeter()
        self._note = ""

    def start(self, recorder: Recorder) -> None:
        import termios
        import tty

        fd = self._in.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._draw(recorder)

    def tick(self, recorder: Recorder) -> list[str]:
        commands = [KEYS[c] for c in self._read_keys() if c in KEYS]
        for command in commands:
            self._note = self._describe(command, recorder)
        if commands or time.monotonic() - self._last_draw >= self._refresh_s:
            self._draw(recorder)
        return commands

    def stop(self, recorder: Recorder) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self._in.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None
        self._note = "stopped"
        self._draw(recorder)

    @staticmethod
    def _describe(command: str, recorder: Recorder) -> str:
        if command == "episode":
            return f"episode {recorder.episode} stopped by hand" if recorder.in_episode else "episode started by hand"
        if command == "restart":
            if recorder.can_restart:
                return f"episode {recorder.episode}: discarded, recording it again"
            if recorder.options.split.mode != "episode":
                return "r: only with --split episode (this file holds more than the episode)"
            return "r: no episode in progress (a finished episode is kept)"
        return "quitting"

    def _read_keys(self) -> str:
        fd = self._in.fileno()
        chars = ""
        while select.select([fd], [], [], 0)[0]:
            data = os.read(fd, 64)
            if not data:
                break
            chars += data.decode(errors="replace")
        return chars

    def _draw(self, recorder: Recorder) -> None:
        now = time.monotonic()
        rates = self._rates.update(now, recorder.received)
        width = shutil.get_terminal_size((120, 40)).columns - 1
        lines = [line[:width] for line in status_lines(recorder, rates, self._note)]  # no wrapping
        up = f"\x1b[{self._drawn}F" if self._drawn else ""
        self._out.write(up + "\x1b[J" + "\n".join(lines) + "\n")
        self._out.flush()
        self._drawn = len(lines)
        self._last_draw = now


class LogControls(Controls):
    """A plain progress line every ``interval_s`` on ``stream`` (no terminal, no keys)."""

    def __init__(self, stream: TextIO = sys.stderr, interval_s: float = 5.0):
        self._stream = stream
        self._interval_s = interval_s
        self._last = 0.0
        self._last_total = 0

    def start(self, recorder: Recorder) -> None:
        self._last = time.monotonic()

    def tick(self, recorder: Recorder) -> list[str]:
        now = time.monotonic()
        if now - self._last >= self._interval_s:
            total = sum(recorder.received.values())
            rate = (total - self._last_total) / (now - self._last)
            drops = sum(_totals(recorder, "drops").values())
            invalid = sum(_totals(recorder, "invalid").values())
            gaps = sum(len(stats.gaps) for stats in recorder.live_stats())
            print(f"[record] {_clock(now - recorder.started)}  {total} messages ({rate:.0f}/s) on "
                  f"{len(recorder.received)} keys, {_episode_text(recorder)}, drops {drops}, invalid {invalid}, "
                  f"gaps {gaps}, files {len(recorder.result.files) + (recorder.current_path is not None)}",
                  file=self._stream, flush=True)
            self._last, self._last_total = now, total
        return []


def format_summary(result: RecordResult) -> str:
    """The closing report of a session."""
    lines = [f"recorded {result.messages} messages in {len(result.files)} file(s) under {result.out_dir} "
             f"({result.elapsed_s:.1f} s; stopped: {result.stopped_by or 'error'})"]
    for stats in result.files:
        lines.append(f"  {stats.path.name}  {stats.messages} messages, drops {stats.total_drops}, "
                     f"invalid {stats.total_invalid}")
    for path in result.discarded:
        lines.append(f"  (discarded and re-recorded: {path.name})")
    if result.after_close:
        lines.append(f"  {result.after_close} samples were delivered after the files were closed (not written)")
    if result.rejoins:
        lines.append(f"  {result.rejoins} publisher(s) met again after an outage: what they sent meanwhile was written "
                     "in the order they sent it" + (f", but for {result.early} samples written before their turn was "
                                                      "known (too much to hold: an episode's start or end in the outage "
                                                      "may have put them in the file beside theirs)" if result.early else ""))
    counts, drops, invalid = result.counts, result.drops, result.invalid
    keys = sorted(set(result.received) | {k for k in counts if key_of_invalid(k) is None})
    if keys:
        width = max(len(k) for k in keys)
        lines.append(f"  {'stream':<{width}} {'received':>9} {'written':>9} {'drops':>6} {'invalid':>7}")
        for key in keys:
            lines.append(f"  {key:<{width}} {result.received.get(key, 0):>9} {counts.get(key, 0):>9} "
                         f"{drops.get(key, 0):>6} {invalid.get(key, 0):>7}")
    lines.append(f"  drops {sum(drops.values())}, invalid {sum(invalid.values())}, "
                 f"unknown keys {len(result.unknown)}")
    for key, why in result.invalid_reasons.items():
        lines.append(f"  invalid on {key} (kept on _invalid/{key}), first: {why}")
    for key, n in result.unknown.items():
        lines.append(f"  unknown key {key}: {n} messages recorded without a schema")
    lines.extend(_gap_lines(result))
    if result.failure:
        lines.append(f"  FAILED: {result.failure}")
    return "\n".join(lines)


#: Gaps listed one by one in a summary; more are counted.
GAP_LINES = 10


def _gap_lines(result: RecordResult) -> list[str]:
    gaps = [(stats.path.name, gap) for stats in result.files for gap in stats.gaps]
    if not gaps and not result.missed:
        return []
    lines = [f"  gaps: {sum(g.count for _, g in gaps)} samples in {len(gaps)} gap(s) could not be recovered "
             f"(written down as teleop.Gap; zenoh reported {result.missed} missed)"]
    for name, gap in gaps[:GAP_LINES]:
        span = (gap.end.ns - gap.start.ns) / 1e9
        lines.append(f"    {name}: {gap.stream} seq {gap.first_seq}-{gap.last_seq} ({gap.count} samples, {span:.2f} s)")
    if len(gaps) > GAP_LINES:
        lines.append(f"    ... and {len(gaps) - GAP_LINES} more (teleop info lists them)")
    return lines
