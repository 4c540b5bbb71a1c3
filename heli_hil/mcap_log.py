"""``telemetry.mcap``: a finished run's logs for the robotics tools (Foxglove, Lichtblick, PlotJuggler).

Written from the CSV logs' lines (telemetry.csv, timing.csv) and the faults, never in the loop: after the
flight (``write_mcap``), or, for a long lockstep flight on two CPUs or more, beside it by the child process
that formats those lines (``heli_hil.log_beside``): the same file, ready a few ms after the flight's end
instead of ~9 us a row after it.  The messages go to mcap's writer in batches (``heli_hil.mcap_batch``:
its bytes, at half its cost).  JSON-encoded
messages with a JSON Schema per channel (the tools' well-known ``jsonschema`` encoding):

* ``/heli/state``: angles, rates, the shaped references and the reference inputs (rad, rad/s),
  the encoder sample counter and the rig's status flags;
* ``/heli/command``: the motor voltages sent (V);
* ``/heli/timing``: lateness, compute, latency (us) and the missed periods so far;
* ``/heli/faults``: each fault of the run (time, phase, kind, detail);
* ``/heli/events``: each request of the control channel and its outcome (events.csv, when the
  flight was operated: time, tick, request, outcome, detail).

Log and publish time are the sample's own time (the flight clock, in ns), so a lockstep run
reads in simulated time.  A value the CSV holds as ``nan`` (no reference input yet) is ``null``.

Encoding a row field by field (``_encoder``) cost as much as the mcap writer itself (60,000 messages for a
20 s flight at 1 kHz), so a row whose every field is already what the JSON holds (a JSON number, an integer
column's a JSON integer, or ``nan``/``inf``/``-inf``: null) is checked in one regex match and its messages
filled in from templates (``_row_encoder``).  Any other row goes through ``_encoder``, which stays the
reference: the fast path gives byte for byte its message data (tests/test_logs.py compares them).
"""
from __future__ import annotations

import csv
import json
import math
import re
from itertools import repeat
from operator import itemgetter
from pathlib import Path

from .mcap_batch import MessageBatch

STATE_FIELDS = ("t", "elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate",
                "ref_elevation", "ref_pitch", "ref_travel", "input_elevation", "input_pitch", "input_travel",
                "sample", "rig_flags")
COMMAND_FIELDS = ("t", "v_front", "v_back")
INTEGER_FIELDS = {"sample", "rig_flags", "tick", "missed_total"}
#: messages handed to the writer at once (heli_hil.mcap_batch)
BATCH_MESSAGES = 6144


def _schema(title: str, fields) -> bytes:
    props = {f: ({"type": "integer"} if f in INTEGER_FIELDS else {"type": ["number", "null"]}) for f in fields}
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def _value(field: str, text: str):
    v = float(text)
    if field in INTEGER_FIELDS:
        return int(v)
    return v if math.isfinite(v) else None


#: a CSV field that is already a JSON number (what the logs' %d / %.Ng give for finite values); a negative
#: zero ("-0", "-0.000000") is not taken as it is: JSON readers differ on its sign, -0.0 keeps it
_JSON_NUMBER = re.compile(r"(?!-0(?:\.0*)?(?:[eE][+-]?[0-9]+)?\Z)"          # not a negative zero
                          r"-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?\Z").match
_JSON_INTEGER = re.compile(r"-?(?:0|[1-9][0-9]*)\Z").match


def _encoder(fields, positions):
    """A function of a CSV row giving the JSON object of ``fields`` (read at ``positions``) as bytes: a value's
    own digits where they are a JSON number already (the logs' usual case: no float parsed and printed
    again), else the value ``_value`` reads (``nan`` is null, an integer column an integer)."""
    plan = [(f, json.dumps(f) + ":", i, _JSON_INTEGER if f in INTEGER_FIELDS else _JSON_NUMBER)
            for f, i in zip(fields, positions)]
    dumps = json.dumps

    def encode(row) -> bytes:
        return ("{" + ",".join([key + (row[i] if number(row[i]) else dumps(_value(f, row[i])))
                                for f, key, i, number in plan]) + "}").encode()
    return encode


#: the fast path's field patterns, for one match of a whole row joined by ",": _JSON_NUMBER's numbers (its
#: negative-zero test ending at the field's "," or the end), captured, or nan/inf/-inf (no capture: null);
#: _JSON_INTEGER's integers; anything but a "," in a column no message takes.  Possessive (++, ?+) as nothing
#: a number's part gives back could be taken by what follows it ("," or the end): the same rows, less work.
_ROW_NUMBER = (r"(?!-0(?:\.0*)?(?:[eE][+-]?[0-9]+)?(?:,|\Z))"
               r"(?:(-?+(?:0|[1-9][0-9]*+)(?:\.[0-9]++)?+(?:[eE][+-]?+[0-9]++)?+)|nan|inf|-inf)")
_ROW_INTEGER = r"(-?+(?:0|[1-9][0-9]*+))"
_ROW_OTHER = r"([^,]*)"


def _row_encoder(columns, *messages):
    """A function of a CSV row of ``columns`` giving the JSON (bytes) of each of ``messages`` (``fields``
    read at ``positions``, as ``_encoder`` takes them, each named as its column), as ``_encoder`` does: one
    match of a row whose every field is taken as it is or is null (a group a column: its text, "null" for
    nan/inf/-inf), else ``_encoder`` itself."""
    messages = [(list(fields), list(positions)) for fields, positions in messages]
    slow = [_encoder(fields, positions) for fields, positions in messages]
    taken = {i for _, positions in messages for i in positions}
    match = re.compile(",".join(_ROW_OTHER if i not in taken else _ROW_INTEGER if c in INTEGER_FIELDS
                                else _ROW_NUMBER for i, c in enumerate(columns))).fullmatch
    fast = [("{" + ",".join(json.dumps(f).replace("%", "%%") + ":%s" for f in fields) + "}",
             itemgetter(*positions) if positions else lambda g: ())
            for fields, positions in messages]

    def encode(row) -> list[bytes]:
        m = match(",".join(row))
        if m is None:
            return [e(row) for e in slow]
        g = m.groups("null")
        return [(template % pick(g)).encode() for template, pick in fast]

    def encode_line(line: str) -> list[bytes]:
        """The same of a row given as its line (no newline) as the logs' own formats write it (no quotes)."""
        m = match(line)
        if m is None:
            row = line.split(",")
            return [e(row) for e in slow]
        g = m.groups("null")
        return [(template % pick(g)).encode() for template, pick in fast]
    encode.line = encode_line
    return encode


class _Messages:
    """The messages of one run's telemetry.mcap, added as write_mcap adds them: ``row`` for each telemetry
    row (with its timing row, paired by index, or None), then ``finish`` (faults, events, the summary)."""

    def __init__(self, fh, header: list[str], theader: list[str] | None) -> None:
        from mcap.writer import Writer

        self._w = w = Writer(fh)
        w.start(profile="", library="heli-hil")
        state_fields = [f for f in STATE_FIELDS if f in header]
        theader = theader or []
        ch = {}
        for topic, title, fields in (("/heli/state", "heli.State", state_fields),
                                     ("/heli/command", "heli.Command", [f for f in COMMAND_FIELDS if f in header]),
                                     ("/heli/timing", "heli.Timing", theader),
                                     ("/heli/faults", "heli.Fault", ("t", "phase", "kind", "detail")),
                                     ("/heli/events", "heli.Event", ("t", "tick", "request", "outcome", "detail"))):
            sid = w.register_schema(name=title, encoding="jsonschema", data=_schema(title, fields))
            ch[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._ch = ch
        idx = {f: header.index(f) for f in header}
        cmd_fields = [f for f in COMMAND_FIELDS if f in idx]
        self._tel_json = _row_encoder(header, (state_fields, [idx[f] for f in state_fields]),
                                      (cmd_fields, [idx[f] for f in cmd_fields]))
        self._timing_json = _row_encoder(theader, (theader, range(len(theader))))
        self._n_timing = len(theader)
        self._seq = 0
        batch = MessageBatch.of(w)
        #: why the rows' messages are added one by one (None: in batches, heli_hil.mcap_batch)
        self.batch_note = batch if isinstance(batch, str) else None
        self._add = batch.add if not isinstance(batch, str) else self._add_each

    def _add_each(self, messages) -> None:
        add = self._w.add_message
        for ch, ns, seq, data in messages:
            add(ch, log_time=ns, publish_time=ns, sequence=seq, data=data)

    def rows(self, rows, trows) -> None:
        """Telemetry rows, each with its timing row (``trows`` as long; None: no timing message for it)."""
        ch = self._ch
        state_ch, cmd_ch, timing_ch = ch["/heli/state"], ch["/heli/command"], ch["/heli/timing"]
        tel_json, timing_json, n_timing = self._tel_json, self._timing_json, self._n_timing
        seq = self._seq
        out: list[tuple] = []
        for row, trow in zip(rows, trows):
            ns = int(round(float(row[0]) * 1e9))
            state, cmd = tel_json(row)
            out.append((state_ch, ns, seq, state))
            out.append((cmd_ch, ns, seq, cmd))
            if trow is not None and len(trow) == n_timing:
                out.append((timing_ch, ns, seq, timing_json(trow)[0]))
            seq += 1
            if len(out) >= BATCH_MESSAGES:   # a block at a time: a whole file's rows are never all in memory
                self._add(out)
                out.clear()
        self._add(out)
        self._seq = seq

    def lines(self, lines, tlines) -> None:
        """``rows`` of rows given as their lines (without their newline) as the logs' own formats write them
        (heli_hil.log_beside): no field split and joined again."""
        ch = self._ch
        state_ch, cmd_ch, timing_ch = ch["/heli/state"], ch["/heli/command"], ch["/heli/timing"]
        tel_json, timing_json, commas = self._tel_json.line, self._timing_json.line, self._n_timing - 1
        seq = self._seq
        out: list[tuple] = []
        for line, tline in zip(lines, tlines):
            ns = int(round(float(line[:line.find(",")]) * 1e9))
            state, cmd = tel_json(line)
            out.append((state_ch, ns, seq, state))
            out.append((cmd_ch, ns, seq, cmd))
            if tline is not None and tline.count(",") == commas:
                out.append((timing_ch, ns, seq, timing_json(tline)[0]))
            seq += 1
            if len(out) >= BATCH_MESSAGES:
                self._add(out)
                out.clear()
        self._add(out)
        self._seq = seq

    def finish(self, faults: list[dict] | None, events: list[dict]) -> None:
        w, dumps = self._w, json.dumps
        for i, f in enumerate(faults or []):
            ns = int(round(max(0.0, float(f.get("t") or 0.0)) * 1e9))
            msg = {k: f.get(k) for k in ("t", "phase", "kind", "detail")}
            w.add_message(self._ch["/heli/faults"], log_time=ns, publish_time=ns, sequence=i, data=dumps(msg).encode())
        for i, e in enumerate(events):
            ns = int(round(max(0.0, e["t"]) * 1e9))
            w.add_message(self._ch["/heli/events"], log_time=ns, publish_time=ns, sequence=i, data=dumps(e).encode())
        w.finish()


def write_mcap(log_dir: str | Path, faults: list[dict] | None = None) -> Path:
    """Write ``log_dir/telemetry.mcap`` from the run's CSV logs; returns its path."""
    log_dir = Path(log_dir)
    out = log_dir / "telemetry.mcap"
    with open(log_dir / "telemetry.csv", newline="") as tf, open(out, "wb") as fh:
        tel = csv.reader(tf)
        header = next(tel)
        timing_path = log_dir / "timing.csv"
        timing = csv.reader(open(timing_path, newline="")) if timing_path.is_file() else None
        theader = next(timing) if timing is not None else None
        m = _Messages(fh, header, theader)
        if timing is None:
            m.rows(tel, repeat(None))
        else:
            m.rows(tel, (next(timing, None) for _ in repeat(None)))
        m.finish(faults, read_events(log_dir))
    return out


def read_events(log_dir: str | Path) -> list[dict]:
    """The rows of ``events.csv`` (heli_hil.operate's log of requests), t and tick as numbers; [] without it.
    A last line cut short (a flight killed mid-write) is left out."""
    path = Path(log_dir) / "events.csv"
    if not path.is_file():
        return []
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            try:
                out.append({"t": float(row["t"]), "tick": int(row["tick"]), "request": row["request"],
                            "outcome": row["outcome"], "detail": row["detail"] or ""})
            except (KeyError, TypeError, ValueError):
                continue
    return out
