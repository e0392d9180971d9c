#!/usr/bin/env python3
"""Checks a recording with the Python `mcap` package, a reader independent of the Rust crate.

    python3 scripts/check_mcap.py FILE.mcap [--expect-topic T ...] [--decode-ros2]

Reads the summary, then every message twice: through the summary's chunk indexes (as viewers
seek) and linearly from the first byte to the end magic with CRCs checked (as a stream reader
does). Prints the message count of every topic. Exits 1 if the file is unreadable or has no
summary (an unfinished file), if an expected topic has no message, or if the summary's message
counts differ from the messages read; exits 2 on bad arguments.

--decode-ros2 also decodes every `cdr` message with its `ros2msg` schema, which needs the
`mcap-ros2-support` package: the check that Foxglove and ROS tools can read the binary topics.
"""

import argparse
import sys
from collections import Counter

from mcap.reader import NonSeekingReader, make_reader


def fail(message: str) -> "NoReturn":  # noqa: F821 (typing only)
    print(f"check_mcap: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("file", help="the .mcap file")
    parser.add_argument(
        "--expect-topic",
        action="append",
        default=[],
        metavar="T",
        help="a topic that must have at least one message (repeatable)",
    )
    parser.add_argument(
        "--decode-ros2",
        action="store_true",
        help="decode every cdr message with its ros2msg schema (needs mcap-ros2-support)",
    )
    args = parser.parse_args()

    decoder_factory = None
    if args.decode_ros2:
        try:
            from mcap_ros2.decoder import DecoderFactory
        except ImportError:
            fail("--decode-ros2 needs the mcap-ros2-support package")
        decoder_factory = DecoderFactory()

    try:
        with open(args.file, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                fail(f"{args.file} has no summary: it was not finished")
            if summary.statistics is None:
                fail(f"{args.file} has a summary without statistics")
            stats = summary.statistics

            indexed = Counter()
            decoded = 0
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                indexed[channel.id] += 1
                if decoder_factory is not None and channel.message_encoding == "cdr":
                    decoder = decoder_factory.decoder_for(channel.message_encoding, schema)
                    if decoder is None:
                        fail(f"no ros2 decoder for {channel.topic} ({schema.name})")
                    decoder(message.data)
                    decoded += 1

        linear = Counter()
        with open(args.file, "rb") as f:
            for _schema, channel, _message in NonSeekingReader(
                f, validate_crcs=True
            ).iter_messages():
                linear[channel.id] += 1
    except SystemExit:
        raise
    except Exception as e:  # any failure to read is the verdict, not a crash
        fail(f"cannot read {args.file}: {type(e).__name__}: {e}")

    channels = summary.channels
    schemas = summary.schemas
    per_topic = Counter()
    rows = []
    for cid in sorted(channels, key=lambda c: channels[c].topic):
        ch = channels[cid]
        schema = schemas.get(ch.schema_id)
        n = indexed.get(cid, 0)
        per_topic[ch.topic] += n
        rows.append(
            (ch.topic, schema.name if schema else "", schema.encoding if schema else "", ch.message_encoding, n)
        )
    width = max([len(r[0]) for r in rows] + [5])
    print(f"{args.file}: {sum(indexed.values())} messages in {len(rows)} channels")
    for topic, sname, sencoding, mencoding, n in rows:
        print(f"  {topic:<{width}}  {n:>10}  {sname} ({sencoding}, {mencoding})")
    if decoder_factory is not None:
        print(f"  decoded {decoded} cdr messages with their ros2msg schemas")

    problems = []
    total_indexed, total_linear = sum(indexed.values()), sum(linear.values())
    if stats.message_count != total_indexed:
        problems.append(f"summary says {stats.message_count} messages, the indexes hold {total_indexed}")
    if stats.message_count != total_linear:
        problems.append(f"summary says {stats.message_count} messages, reading the file yields {total_linear}")
    for cid in set(stats.channel_message_counts) | set(indexed) | set(linear):
        expected = stats.channel_message_counts.get(cid, 0)
        if indexed.get(cid, 0) != expected or linear.get(cid, 0) != expected:
            topic = channels[cid].topic if cid in channels else f"channel {cid}"
            problems.append(
                f"{topic}: summary {expected}, indexed {indexed.get(cid, 0)}, linear {linear.get(cid, 0)}"
            )
    for topic in args.expect_topic:
        if per_topic.get(topic, 0) == 0:
            problems.append(f"expected topic {topic} has no message")
    if problems:
        fail("; ".join(problems))
    print("check_mcap: OK")


if __name__ == "__main__":
    main()
