"""Messages per chunk of an MCAP file, read with Python's `mcap` package (independent of the
Rust reader): the chunk indexes of the summary give each chunk's offset and length; each chunk
record is read at its offset and broken up (CRC checked) into its records.

Usage: chunk_messages.py chunks FILE    -> [{"offset", "length", "messages": [[channel, seq, log_time], ...]}]
       chunk_messages.py messages FILE  -> {"messages": [[channel, seq, log_time], ...],
                                            "metadata": {name: {key: value}}}
"""

import json
import sys

from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader, breakup_chunk


def chunks(path):
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset)
            chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
            msgs = [
                [r.channel_id, r.sequence, r.log_time]
                for r in breakup_chunk(chunk, validate_crc=True)
                if isinstance(r, Message)
            ]
            out.append({"offset": ci.chunk_start_offset, "length": ci.chunk_length, "messages": msgs})
    return out


def messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        msgs = [
            [m.channel_id, m.sequence, m.log_time]
            for _, _, m in reader.iter_messages(log_time_order=False)
        ]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return {"messages": msgs, "metadata": metadata}


if __name__ == "__main__":
    what, path = sys.argv[1], sys.argv[2]
    print(json.dumps(chunks(path) if what == "chunks" else messages(path)))
