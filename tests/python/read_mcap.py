"""Read a cusp recording with the `mcap` package and print a JSON summary on stdout:
counts per topic, the step numbers of requests and replies in file order, and every reply's
pressures (so the Rust test can compare them with what cusp itself reads).

    python read_mcap.py run.mcap
"""
import json
import sys

from mcap.reader import make_reader


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()} if summary else {}
        schemas = {s.name: s.encoding for s in summary.schemas.values()} if summary else {}
        out = {"requests": [], "replies": [], "pressures": [], "schemas": schemas,
               "encodings": sorted({c.message_encoding for c in summary.channels.values()}) if summary else [],
               "metadata": {}, "attachments": []}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            msg = json.loads(message.data)
            if channel.topic == "/cusp/to_circulation":
                out["requests"].append([msg["type"], msg.get("step", 0), message.log_time])
            elif channel.topic == "/cusp/from_circulation":
                out["replies"].append([msg["type"], msg.get("step", 0), message.log_time])
                if msg["type"] == "pressures":
                    out["pressures"].append(msg["pressures"])
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            out["attachments"].append(a.name)
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
