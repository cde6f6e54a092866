"""Logs read despite damage: a tlog or MCAP cut short, zeros never written, garbage between tlog records, and
MCAP chunks that fail their CRC or whose framing is broken. Every intact record is read, and each departure
from a whole file is a Damage note: on the source, on stderr (one line) and in `replay --json`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import scenario
from quadfdi.daemon.cli import main
from quadfdi.daemon.damage import Damage, DamageKind
from quadfdi.daemon.mcap_log import RAW_TOPIC, McapLog, read_mcap
from quadfdi.daemon.sources import McapSource, TlogSource, controlled_flights, open_source
from quadfdi.models.errors import DataError
from quadfdi.sim.run import simulate
from quadfdi.sim.telemetry import flight_packets

START = 1_765_000_000.0
N_ATTITUDE = 300
REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "reallogs"
#: What the real tlogs hold besides whole records (kind, and where known the bytes' reason): two end in a
#: page of zeros, one holds a zeroed page in the middle, two have packets this dialect does not decode.
REAL_DAMAGE = {
    "ardusub_small.tlog": [(DamageKind.DAMAGED, "not whole tlog records")],
    "codelever_2013-10-13_16-58-51.tlog": [],
    "codelever_2013-10-13_18-31-24.tlog": [],
    "codelever_2013-10-13_18-50-10.tlog": [(DamageKind.TRUNCATED, "its last 9 bytes are no whole record")],
    "olivieri_20211123-010337.tlog": [(DamageKind.TRUNCATED, "its last 2955 bytes are zeros, never written")],
    "olivieri_20211202-132613.tlog": [(DamageKind.DAMAGED, "zeros, never written")],
    "olivieri_20211202-132614.tlog": [],
    "olivieri_20211208-151342.tlog": [(DamageKind.TRUNCATED, "its last 3896 bytes are zeros, never written")],
    "olivieri_20211208-151717.tlog": [(DamageKind.DAMAGED, "not whole tlog records")],
    "uavlogviewer_vtol.tlog": [],
}


# -- tlog ----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def records() -> list[bytes]:
    """The records of a 10 s simulated flight's tlog (8-byte stamp and one packet each)."""
    packets = flight_packets(simulate(scenario(duration_s=10.0)))
    return [int((START + p.t) * 1e6).to_bytes(8, "big") + p.data for p in packets]


def _offsets(records: list[bytes]) -> list[int]:
    """Byte offset of each record in the file they make, and the file's size last."""
    out = [0]
    for record in records:
        out.append(out[-1] + len(record))
    return out


def _read(source: TlogSource | McapSource) -> tuple[list[Any], list[Damage]]:
    messages = list(source)
    return messages, source.damage


def test_whole_tlog_has_no_damage(records: list[bytes], tmp_path: Path) -> None:
    path = tmp_path / "whole.tlog"
    path.write_bytes(b"".join(records))
    messages, damage = _read(TlogSource(path))
    assert len(messages) == len(records) and damage == []


def test_tlog_cut_mid_record_is_noted_where_its_last_whole_record_ends(records: list[bytes], tmp_path: Path) -> None:
    offsets = _offsets(records)
    k = len(records) // 2
    path = tmp_path / "cut.tlog"
    path.write_bytes(b"".join(records)[:offsets[k] + 11])
    messages, damage = _read(TlogSource(path))
    assert len(messages) == k
    assert damage == [Damage(str(path), DamageKind.TRUNCATED, offsets[k], offsets[k] + 11,
                             "its last 11 bytes are no whole record", size=11)]
    assert damage[0].message == (f"{path} ends mid-record at byte {offsets[k]} (truncated file: its last 11 bytes "
                                 "are no whole record); read what came before")


def test_tlog_ending_in_zeros_never_written(records: list[bytes], tmp_path: Path) -> None:
    """As a file whose last page was never written after a power cut (two of the real logs end so)."""
    offsets = _offsets(records)
    path = tmp_path / "zeros.tlog"
    path.write_bytes(b"".join(records[:-3]) + bytes(2955))
    messages, damage = _read(TlogSource(path))
    assert len(messages) == len(records) - 3
    assert [(d.kind, d.offset, d.end, d.reason) for d in damage] == [
        (DamageKind.TRUNCATED, offsets[-4], offsets[-4] + 2955, "its last 2955 bytes are zeros, never written")]


def test_garbage_between_tlog_records_is_one_note(records: list[bytes], tmp_path: Path) -> None:
    offsets = _offsets(records)
    junk = bytes(range(1, 51))  # no 0xFD/0xFE start marker among them
    path = tmp_path / "junk.tlog"
    path.write_bytes(b"".join(records[:10]) + junk + b"".join(records[10:20]) + junk + b"".join(records[20:]))
    messages, damage = _read(TlogSource(path))
    assert len(messages) == len(records)
    assert len(damage) == 1
    note = damage[0]
    assert (note.kind, note.offset, note.end, note.size, note.places) == (
        DamageKind.DAMAGED, offsets[10], offsets[20] + 2 * len(junk), 2 * len(junk), 2)
    assert note.message.startswith(f"{path}: skipped 100 bytes in 2 places between bytes {offsets[10]} and ")


@pytest.mark.skipif(not REAL_LOGS.is_dir(), reason=f"real logs not found at {REAL_LOGS}")
@pytest.mark.parametrize("name", sorted(REAL_DAMAGE))
def test_real_tlogs_cut_short_or_with_zeroed_pages_are_noted(name: str) -> None:
    path = REAL_LOGS / name
    if not path.exists():
        pytest.skip(f"{path} not found")
    _, damage = _read(TlogSource(path))
    expected = REAL_DAMAGE[name]
    assert len(damage) == len(expected), damage
    assert all(d.kind is kind and d.reason.startswith(why) for d, (kind, why) in zip(damage, expected, strict=True))


def _replay(*args: str | Path) -> Any:
    return CliRunner().invoke(main, ["replay", *map(str, args)])


def test_replay_of_a_cut_tlog_says_so_on_stderr_and_in_json(records: list[bytes], tmp_path: Path) -> None:
    offsets = _offsets(records)
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"".join(records)[:offsets[-2] + 5])
    result = _replay(path, "--json", "--events", tmp_path / "events.jsonl")
    assert result.exit_code == 0, result.output
    line = (f"replay: {path} ends mid-record at byte {offsets[-2]} (truncated file: its last 5 bytes are no whole "
            "record); read what came before")
    assert [s for s in result.stderr.splitlines() if "mid-record" in s] == [line]
    summary = json.loads(result.stdout)
    assert summary["messages"] == len(records) - 1
    assert [(d["kind"], d["offset"], d["end"], d["size"]) for d in summary["damage"]] == [
        ("truncated", offsets[-2], offsets[-2] + 5, 5)]
    path.write_bytes(b"".join(records))
    whole = _replay(path, "--json", "--events", tmp_path / "events.jsonl")
    assert json.loads(whole.stdout)["damage"] == [] and "mid-record" not in whole.stderr


def test_identify_prints_the_note_before_refusing_a_short_flight(records: list[bytes], tmp_path: Path) -> None:
    offsets = _offsets(records)
    path = tmp_path / "short.tlog"
    path.write_bytes(b"".join(records)[:offsets[-2] + 5])
    notes: list[Damage] = []
    controlled_flights(path, on_damage=notes.append)
    assert [(d.kind, d.offset) for d in notes] == [(DamageKind.TRUNCATED, offsets[-2])]
    result = CliRunner().invoke(main, ["identify", str(path), "--out", str(tmp_path / "m")])
    assert result.exit_code == 2  # 10 s is too short to identify a model
    assert f"identify: {notes[0].message}" in result.stderr.splitlines()


# -- MCAP ----------------------------------------------------------------------------------------

def _attitudes() -> list[Any]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    return [parser.parse_buffer(mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))[0]
            for i in range(N_ATTITUDE)]


@pytest.fixture(scope="module")
def mcap_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[Any]]:
    """A finished MCAP of N_ATTITUDE ATTITUDEs (time_boot_ms = i, log time START + i/100 s; each on
    /mavlink/raw and /mavlink/ATTITUDE) in small chunks, and its chunk indexes as mcap's summary gives them."""
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    with McapLog(path, chunk_size=2048) as log:
        for i, msg in enumerate(_attitudes()):
            log.mavlink(START + i * 0.01, msg, i * 1e-3)
    with open(path, "rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    return path.read_bytes(), chunks


def _in_chunk(chunk: Any) -> set[int]:
    """time_boot_ms of the ATTITUDEs in a chunk (from its log-time range in the chunk index)."""
    return {i for i in range(N_ATTITUDE) if chunk.message_start_time <= round((START + i * 0.01) * 1e9)
            <= chunk.message_end_time}


def _boot_ms(path: Path) -> tuple[list[int], list[Damage]]:
    source = McapSource(path)
    return [m.msg.time_boot_ms for m in source], source.damage


def test_whole_mcap_has_no_damage(mcap_file: tuple[bytes, list[Any]], tmp_path: Path) -> None:
    path = tmp_path / "whole.mcap"
    path.write_bytes(mcap_file[0])
    assert _boot_ms(path) == (list(range(N_ATTITUDE)), [])


def test_a_chunk_failing_its_crc_is_skipped_and_reading_goes_on(mcap_file: tuple[bytes, list[Any]],
                                                                 tmp_path: Path) -> None:
    data, chunks = mcap_file
    bad = chunks[len(chunks) // 2]
    damaged = bytearray(data)
    damaged[bad.chunk_start_offset + bad.chunk_length - 8] ^= 0x01  # a bit of its compressed data
    path = tmp_path / "crc.mcap"
    path.write_bytes(bytes(damaged))
    got, damage = _boot_ms(path)
    lost = _in_chunk(bad)
    assert lost and got == [i for i in range(N_ATTITUDE) if i not in lost]  # the chunks before and after it
    assert len(damage) == 1
    note = damage[0]
    end = bad.chunk_start_offset + bad.chunk_length
    assert (note.kind, note.offset, note.end, note.size) == (DamageKind.DAMAGED, bad.chunk_start_offset, end,
                                                             bad.chunk_length)
    assert note.messages_lost == 2 * len(lost)  # raw and JSON, from the chunk's message indexes
    assert note.reason.startswith("chunk ")
    assert note.message.startswith(f"{path}: skipped bytes {bad.chunk_start_offset}-{end} (chunk ")

    result = _replay(path, "--json", "--events", tmp_path / "events.jsonl")
    assert result.exit_code == 0, result.output
    assert f"replay: {note.message}" in result.stderr.splitlines()
    summary = json.loads(result.stdout)
    assert summary["messages"] == len(got)
    assert summary["damage"] == [note.to_dict()]
    assert summary["damage"][0]["kind"] == "damaged" and summary["damage"][0]["messages_lost"] == 2 * len(lost)


@pytest.mark.parametrize("flip", [0x80, 0xFF])
def test_a_chunk_whose_opcode_byte_is_hit_is_reported_not_skipped_in_silence(flip: int,
                                                                            mcap_file: tuple[bytes, list[Any]],
                                                                            tmp_path: Path) -> None:
    """Opcodes from 0x80 are private records, which readers skip; a chunk whose opcode (0x06) lost a bit
    is one, so without a note its messages would vanish unsaid."""
    data, chunks = mcap_file
    bad = chunks[len(chunks) // 2]
    damaged = bytearray(data)
    damaged[bad.chunk_start_offset] ^= flip
    path = tmp_path / "opcode.mcap"
    path.write_bytes(bytes(damaged))
    got, damage = _boot_ms(path)
    lost = _in_chunk(bad)
    assert got == [i for i in range(N_ATTITUDE) if i not in lost]
    assert [(d.kind, d.offset, d.messages_lost) for d in damage] == [(DamageKind.DAMAGED, bad.chunk_start_offset,
                                                                      2 * len(lost))]
    assert f"private opcode 0x{0x06 ^ flip:02x}" in damage[0].reason


@pytest.mark.parametrize("field", ["opcode", "length"])
def test_broken_framing_reads_on_at_the_next_intact_chunk(field: str, mcap_file: tuple[bytes, list[Any]],
                                                          tmp_path: Path) -> None:
    data, chunks = mcap_file
    k = len(chunks) // 2
    bad, after = chunks[k], chunks[k + 1]
    damaged = bytearray(data)
    if field == "opcode":
        damaged[bad.chunk_start_offset] = 0x42  # no MCAP opcode
    else:
        damaged[bad.chunk_start_offset + 6] = 0x10  # a length far beyond the end of the file
    path = tmp_path / f"{field}.mcap"
    path.write_bytes(bytes(damaged))
    got, damage = _boot_ms(path)
    assert got == [i for i in range(N_ATTITUDE) if i not in _in_chunk(bad)]
    assert [(d.kind, d.offset, d.end) for d in damage] == [
        (DamageKind.DAMAGED, bad.chunk_start_offset, after.chunk_start_offset)]


def test_mcap_cut_mid_chunk(mcap_file: tuple[bytes, list[Any]], tmp_path: Path) -> None:
    data, chunks = mcap_file
    k = len(chunks) // 2
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[:chunks[k].chunk_start_offset + 100])
    got, damage = _boot_ms(path)
    assert got == sorted(set().union(*(_in_chunk(c) for c in chunks[:k])))
    assert [(d.kind, d.offset, d.size) for d in damage] == [(DamageKind.TRUNCATED, chunks[k].chunk_start_offset, 100)]
    assert damage[0].message.startswith(f"{path} ends mid-record at byte {chunks[k].chunk_start_offset} "
                                        f"(truncated file: a chunk record of {chunks[k].chunk_length} bytes cut "
                                        "after 100; no summary or footer)")


def test_mcap_without_summary_and_footer_is_unfinished(mcap_file: tuple[bytes, list[Any]], tmp_path: Path) -> None:
    """Cut where a chunk and its indexes end, as a daemon killed after a flush leaves it."""
    data, chunks = mcap_file
    k = len(chunks) // 2
    path = tmp_path / "killed.mcap"
    path.write_bytes(data[:chunks[k].chunk_start_offset])
    got, damage = _boot_ms(path)
    assert len(got) == len(set().union(*(_in_chunk(c) for c in chunks[:k])))
    assert [(d.kind, d.offset, d.end) for d in damage] == [
        (DamageKind.UNFINISHED, chunks[k].chunk_start_offset, chunks[k].chunk_start_offset)]
    assert "without the summary and footer of a finished MCAP" in damage[0].message


def test_first_chunk_damaged_channels_come_from_the_summary(mcap_file: tuple[bytes, list[Any]],
                                                           tmp_path: Path) -> None:
    """The channels are defined in the first chunk: a finished file still names them in its summary."""
    data, chunks = mcap_file
    first = chunks[0]
    damaged = bytearray(data)
    damaged[first.chunk_start_offset + first.chunk_length - 8] ^= 0x01
    path = tmp_path / "first.mcap"
    path.write_bytes(bytes(damaged))
    got, damage = _boot_ms(path)
    assert got == [i for i in range(N_ATTITUDE) if i not in _in_chunk(first)]
    assert [(d.kind, d.offset) for d in damage] == [(DamageKind.DAMAGED, first.chunk_start_offset)]

    # cut before the summary as well: the messages after it are on channels defined nowhere
    cut = tmp_path / "first_cut.mcap"
    cut.write_bytes(bytes(damaged[:chunks[-1].chunk_start_offset]))
    notes: list[Damage] = []
    assert list(read_mcap(cut, on_damage=notes.append)) == []
    kinds = [d.kind for d in notes]
    assert kinds == [DamageKind.DAMAGED, DamageKind.UNFINISHED, DamageKind.LOST_CHANNEL]
    in_between = set().union(*(_in_chunk(c) for c in chunks[1:-1]))
    assert notes[2].messages_lost == 2 * len(in_between)
    with pytest.raises(DataError, match=rf"without a {RAW_TOPIC} channel .*damaged bytes {first.chunk_start_offset}-"):
        open_source(cut)
