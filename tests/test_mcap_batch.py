"""heli_hil.mcap_batch against mcap's own Writer.add_message: the same file to the byte, whatever the batches,
the chunk boundaries, the channels' order or the times; and on an mcap it was not checked against, the messages
one by one (the same file), said."""
from __future__ import annotations

import io
import json

import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from heli_hil import mcap_batch
from heli_hil.mcap_batch import MessageBatch

_MESSAGE = st.tuples(st.integers(0, 2), st.integers(0, 2 ** 40), st.integers(0, 2 ** 32 - 1),
                     st.binary(min_size=0, max_size=600))


def _writer(fh, chunk_size: int, compression) -> tuple[Writer, list[int]]:
    w = Writer(fh, chunk_size=chunk_size, compression=compression)
    w.start(profile="", library="test")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    return w, [w.register_channel(topic=f"/t{i}", message_encoding="json", schema_id=sid) for i in range(3)]


def _file(messages, cuts, chunk_size: int, compression, batched: bool, one_by_one_between: bool = False) -> bytes:
    fh = io.BytesIO()
    w, channels = _writer(fh, chunk_size, compression)
    batch = MessageBatch.of(w)
    assert not isinstance(batch, str), batch
    msgs = [(channels[c], ns, seq, data) for c, ns, seq, data in messages]
    start = 0
    for k, end in enumerate(sorted(set(cuts)) + [len(msgs)]):
        block = msgs[start:end]
        if batched and not (one_by_one_between and k % 2):
            batch.add(block)
        else:
            for ch, ns, seq, data in block:
                w.add_message(ch, log_time=ns, publish_time=ns, sequence=seq, data=data)
        start = end
    w.finish()
    return fh.getvalue()


@given(st.lists(_MESSAGE, max_size=120), st.lists(st.integers(0, 120), max_size=6), st.integers(1, 4000),
       st.sampled_from([CompressionType.NONE, CompressionType.ZSTD]), st.booleans())
@settings(max_examples=300, deadline=None)
def test_a_batch_gives_the_file_add_message_gives(messages, cuts, chunk_size, compression, mixed):
    """Any messages (times out of order, empty data, a chunk closed after nearly every message or never), cut
    into batches anywhere, some of them added one by one in between: the bytes of add_message one by one."""
    cuts = [c for c in cuts if c <= len(messages)]
    want = _file(messages, [], chunk_size, compression, batched=False)
    assert _file(messages, cuts, chunk_size, compression, batched=True, one_by_one_between=mixed) == want


def test_a_batch_file_reads_back_as_its_messages(tmp_path):
    messages = [(i % 3, 1_000_000 * i, i, json.dumps({"i": i}).encode()) for i in range(5000)]
    data = _file(messages, [1234, 4000], 20_000, CompressionType.ZSTD, batched=True)
    got = [(ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in make_reader(io.BytesIO(data)).iter_messages()]
    assert got == [(f"/t{c}", ns, seq, d) for c, ns, seq, d in messages]


def test_an_unchecked_mcap_release_adds_its_messages_one_by_one_and_says_so(tmp_path, monkeypatch):
    """A release whose writer was not read against this (not in CHECKED): no batch, why in one line; the run's
    telemetry.mcap the same, from the same CSVs."""
    import mcap
    from heli_hil.cli import main
    from heli_hil.mcap_log import _Messages, write_mcap
    from tests._runs import write_config
    cfg = write_config(tmp_path, duration=2.0)
    d = tmp_path / "l"
    assert main(["run", str(cfg), "--log-dir", str(d)]) == 0
    s = json.loads((d / "summary.json").read_text())
    assert s["mcap_batch_note"] is None
    batched = (d / "telemetry.mcap").read_bytes()
    monkeypatch.setattr(mcap, "__version__", "1.3.1")
    why = mcap_batch.unsupported()
    assert why is not None and "mcap 1.3.1" in why and "checked" in why
    assert _Messages(io.BytesIO(), ["t"], ["tick"]).batch_note == why
    write_mcap(d, s["faults"])
    assert (d / "telemetry.mcap").read_bytes() == batched
    assert main(["run", str(cfg), "--log-dir", str(tmp_path / "old")]) == 0
    assert json.loads((tmp_path / "old" / "summary.json").read_text())["mcap_batch_note"] == why


@pytest.mark.parametrize("attr", ["_Writer__chunk_builder", "_Writer__statistics"])
def test_a_writer_without_what_the_batch_takes_is_refused(attr):
    w, _ = _writer(io.BytesIO(), 1024, CompressionType.NONE)
    object.__delattr__(w, attr)
    why = MessageBatch.of(w)
    assert isinstance(why, str) and "without what heli_hil.mcap_batch takes" in why
