"""What the long-running commands (fleet, emulate, demo) say: Python logging to stderr.

Text (the default) reads as before: ``usvlink fleet: [    12.3 s] usv1 hands-off: ...``. With
``--log-json`` every record is one JSON object on one line (for journald and log shippers):
``time`` (unix s), ``level``, ``logger``, ``message`` and the record's fields, e.g. ``t_s`` (the
mission clock), ``vessel``, ``reason``, ``kind`` ("event", "progress", "contact", ...).

A progress record (``kind: progress``) on a terminal is a status line rewritten in place (``\\r``);
anywhere else it is a line like any other, so log files hold no carriage returns. ``--quiet`` is
``--log-level warning``: no progress, no events, the warnings and errors still.
"""
from __future__ import annotations

import json
import logging
import sys

LEVELS = ("debug", "info", "warning", "error")
FIELDS = ("t_s", "vessel", "reason", "kind", "boat", "with", "clearance_m")  # kept as JSON fields
PROGRESS = "progress"


def progress_extra(**fields) -> dict:
    """The ``extra`` of a progress record."""
    return {"kind": PROGRESS, **fields}


class JsonLines(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {"time": round(record.created, 3), "level": record.levelname.lower(), "logger": record.name,
               "message": record.getMessage()}
        for k in FIELDS:
            v = getattr(record, k, None)
            if v is not None:
                out[k] = v
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, ensure_ascii=False, default=str)


class Text(logging.Formatter):
    """``usvlink <command>: [t s] vessel message``, as the commands have always printed."""

    def __init__(self, command: str):
        super().__init__()
        self.prefix = f"usvlink {command}: "

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if getattr(record, "kind", None) == "event":
            who = f" {record.vessel}" if getattr(record, "vessel", None) else ""
            text = f"[{record.t_s:8.1f} s]{who} {text}"
        if record.levelno >= logging.WARNING and getattr(record, "kind", None) != "event":
            text = f"{record.levelname.lower()}: {text}"
        out = self.prefix + text
        if record.exc_info:
            out += "\n" + self.formatException(record.exc_info)
        return out


class StderrHandler(logging.StreamHandler):
    """Progress in place on a terminal (cleared before any other line), plain lines elsewhere."""

    def __init__(self, stream, formatter: logging.Formatter):
        super().__init__(stream)
        self._stream = stream  # None: whatever sys.stderr is at each record (as logging's last resort)
        self.setFormatter(formatter)
        self.in_place = isinstance(formatter, Text) and self.stream.isatty()
        self._status_shown = False

    @property
    def stream(self):
        return sys.stderr if self._stream is None else self._stream

    @stream.setter
    def stream(self, value) -> None:
        self._stream = value

    def emit(self, record: logging.LogRecord) -> None:
        try:
            progress = getattr(record, "kind", None) == PROGRESS
            if self.in_place and (progress or self._status_shown):
                self.stream.write("\r\033[K")
                self._status_shown = False
            if self.in_place and progress:
                self.stream.write(self.format(record))
                self._status_shown = True
                self.flush()
                return
            super().emit(record)
        except Exception:
            self.handleError(record)

    def end_status(self) -> None:
        """Leave the status line as the last line (a newline after it)."""
        if self._status_shown:
            self.stream.write("\n")
            self.flush()
            self._status_shown = False


def setup(command: str, level: str = "info", json_lines: bool = False, quiet: bool = False, stream=None) -> None:
    """The ``usvlink`` loggers (the emulator's is ``usvlink.emulate``) to ``stream`` (stderr), at
    ``level`` (``quiet``: at least warning)."""
    handler = StderrHandler(stream, JsonLines() if json_lines else Text(command))
    log = logging.getLogger("usvlink")
    log.handlers = [handler]
    log.setLevel(logging.WARNING if quiet and level in ("debug", "info") else getattr(logging, level.upper()))
    log.propagate = False


def _handlers():
    return [h for h in logging.getLogger("usvlink").handlers if isinstance(h, StderrHandler)]


def progress_in_place() -> bool:
    """Whether progress records rewrite one line (text on a terminal)."""
    return any(h.in_place for h in _handlers())


def end_status() -> None:
    for h in _handlers():
        h.end_status()


def add_arguments(p) -> None:
    """--log-level and --log-json on a subcommand's parser."""
    p.add_argument("--log-level", choices=LEVELS, default="info", help="least severe records shown (default info)")
    p.add_argument("--log-json", action="store_true", help="one JSON object per line on stderr (journald, log shippers)")
