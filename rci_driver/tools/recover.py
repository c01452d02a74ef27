"""Recover a session whose recorder was killed before close(): copy every intact chunk of the
truncated MCAP into a complete one (indexes, summary, `rosbag2` record) with a metadata.yaml.

    python -m rci_driver.tools.recover <bag folder or .mcap> [--out DIR]

The recorder finishes a chunk at least every flush_interval (0.5 s), so what is lost is the
chunk being filled when the process died (and a chunk cut in half by the kill). The damaged
file is left as it is; the recovered bag goes to <bag>_recovered/ unless --out says otherwise.
"""

from __future__ import annotations

import argparse
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from rci_driver.recording import bagmeta

SKIP_METADATA = ("rosbag2",)  # rebuilt from what was recovered


@dataclass
class Recovered:
    source: Path
    bag: Path  # the recovered bag folder
    mcap: Path
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0  # chunks that failed to decompress or whose CRC did not match
    complete: bool = False  # the source had its summary: nothing was lost
    tail_bytes: int = 0  # bytes at the end that could not be read as records
    last_time_ns: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    problem: str = ""


def source_file(bag: Path) -> Path:
    files = bagmeta.mcap_files(bag) if Path(bag).is_dir() else [Path(bag)]
    if len(files) != 1:
        raise ValueError(f"{bag}: holds {len(files)} MCAP files; name the one to recover")
    if not files[0].is_file():
        raise FileNotFoundError(f"{files[0]}: no such file")
    return files[0]


def default_output(bag: Path) -> Path:
    bag = Path(bag)
    base = bag if bag.is_dir() else bag.with_suffix("")
    return base.with_name(base.name + "_recovered")


def recover(bag, out=None) -> Recovered:
    """Copy the readable part of `bag` into a new bag folder (default <bag>_recovered)."""
    src = source_file(Path(bag))
    out = Path(out) if out is not None else default_output(Path(bag))
    out.mkdir(parents=True, exist_ok=True)
    dst = out / src.name
    if dst.resolve() == src.resolve():
        raise ValueError(f"--out {out} is the damaged bag's own folder: choose another")
    result = Recovered(src, out, dst)
    info = bagmeta.BagInfo(dst.name)
    schemas: dict[int, tuple[int, str]] = {}  # source id -> (new id, name)
    channels: dict[int, tuple[int, bagmeta.TopicInfo]] = {}
    size = src.stat().st_size
    with open(src, "rb") as f, open(dst, "wb") as o:
        writer = Writer(o, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="rci_driver.tools.recover")
        reader = StreamReader(f, emit_chunks=True)
        position = 0

        def take(record) -> None:
            if isinstance(record, Schema) and record.id not in schemas:
                sid = writer.register_schema(record.name, record.encoding, record.data)
                schemas[record.id] = (sid, record.name)
            elif isinstance(record, Channel) and record.id not in channels:
                sid, type_name = schemas.get(record.schema_id, (0, ""))
                meta = dict(record.metadata)
                cid = writer.register_channel(record.topic, record.message_encoding, sid, meta)
                topic = bagmeta.TopicInfo(record.topic, _ros_type(type_name),
                                          meta.get("offered_qos_profiles", ""),
                                          meta.get("topic_type_hash", ""))
                info.topics.append(topic)
                channels[record.id] = (cid, topic)
            elif isinstance(record, Message) and record.channel_id in channels:
                cid, topic = channels[record.channel_id]
                writer.add_message(cid, record.log_time, record.data, record.publish_time,
                                   record.sequence)
                topic.count += 1
                info.add_time(record.log_time)
                result.messages += 1
                result.last_time_ns = max(result.last_time_ns, record.log_time)
            elif isinstance(record, Metadata) and record.name not in SKIP_METADATA:
                writer.add_metadata(record.name, dict(record.metadata))

        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception:  # noqa: BLE001 - a damaged chunk: skip it, go on
                        result.bad_chunks += 1
                        continue
                    result.chunks += 1
                    for r in inner:
                        take(r)
                elif isinstance(record, (DataEnd, Footer)):
                    result.complete = True
                    break
                else:
                    take(record)
                position = f.tell()
        except (McapError, ValueError, EOFError, struct.error) as e:  # the cut-off end
            result.problem = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        if not result.complete:
            result.tail_bytes = max(0, size - position)
        result.topics = {t.name: t.count for t in info.topics}
        info.custom = {"rci_recover.source": str(src),
                       "rci_recover.tail_bytes": str(result.tail_bytes),
                       "rci_recover.bad_chunks": str(result.bad_chunks)}
        writer.add_metadata("rci_recover", info.custom)
        writer.add_metadata("rosbag2", {"serialized_metadata": info.serialized()})
        writer.finish()
    info.write_yaml(out)
    return result


def _ros_type(schema_name: str) -> str:
    """The bag's 'pkg/msg/Type' for a schema name (written either way by different tools)."""
    parts = schema_name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else schema_name


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rci_driver.tools.recover",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="the damaged bag folder or .mcap file")
    p.add_argument("--out", type=Path, help="folder for the recovered bag "
                   "(default: <bag>_recovered beside it)")
    a = p.parse_args(argv)
    try:
        r = recover(a.bag, a.out)
    except (OSError, ValueError) as e:
        print(f"recover: {e}", file=sys.stderr)
        return 2
    state = "was complete" if r.complete else (
        f"was truncated: {r.tail_bytes} bytes at the end unreadable"
        + (f" ({r.problem})" if r.problem else ""))
    print(f"{r.source} {state}; {r.chunks} chunks read, {r.bad_chunks} damaged skipped")
    print(f"recovered {r.messages} messages into {r.bag}")
    for topic, n in r.topics.items():
        print(f"  {topic}: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
